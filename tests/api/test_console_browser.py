"""The console in a real browser (Debian's chromium and chromium-driver through selenium) against a running service.

A uvicorn server in a thread serves a copy of the test registry on a free loopback port; the browser checks the
registry table and a version switch with the token, watches a twin session update, uploads a small recording,
follows its diagnosis to the report, evaluates a model on it, and checks keyboard navigation, the dark scheme and
a tablet width. Screenshots are kept as artefacts: $WRENCH_TEST_ARTIFACTS/console (else a pytest tmp dir); with
WRENCH_DOCS_SCREENSHOTS=1 one per view is also copied to docs/images/ for docs/console.md.

In CI (CI set, as .ci/run does) a missing browser fails these tests; elsewhere they skip without one.
"""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time
from pathlib import Path

import httpx
import pytest
from api_testlib import TOKEN

from service.api.app import create_app
from service.api.settings import Settings
from service.bundles.registry import Registry

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
IN_CI = bool(os.environ.get("CI"))
DOCS_IMAGES = Path(__file__).resolve().parents[2] / "docs" / "images"
WAIT_S = 180.0  # deadlines of conditions (a spawned worker on a loaded 2-core machine); never a fixed sleep


def _browser_or_skip() -> None:
    missing = []
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("selenium (pip install -e '.[dev]')")
    if CHROMIUM is None or CHROMEDRIVER is None:
        missing.append("chromium and chromium-driver (apt-get install chromium chromium-driver)")
    if missing:
        message = "browser tests need " + " and ".join(missing)
        if IN_CI:
            pytest.fail(message)
        pytest.skip(message)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small twin recording of iiwa7 (5000 samples at 250 Hz, true wrench included), as a file to upload."""
    from service.recordings import save_recording
    from service.robots import get_robot
    from service.sim.effects import parse_effects
    from service.sim.scenarios.moving import excitation

    robot = get_robot("iiwa7")
    rec = excitation(robot, 2, 3, parse_effects("coulomb(j2=1.5),noise(j1=0.006,j2=0.006,j3=0.004,j4=0.004,"
                                                "j5=0.004,j6=0.002,j7=0.002)", robot), rate_hz=250.0)
    path = tmp_path_factory.mktemp("upload") / "iiwa7-excitation.parquet"
    save_recording(rec, path)
    return path


@pytest.fixture(scope="module")
def service_url(template_registry: Path, tmp_path_factory: pytest.TempPathFactory):
    import uvicorn

    _browser_or_skip()
    root = tmp_path_factory.mktemp("console-registry") / "models"
    shutil.copytree(template_registry, root)
    settings = Settings(registry=root, token=TOKEN, grpc_port=None)
    app = create_app(settings, Registry(root, TOKEN))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="console-test-server", daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + WAIT_S
    while True:
        try:
            if httpx.get(f"{url}/readyz", timeout=2.0).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline or not thread.is_alive():
            raise AssertionError(f"the service at {url} was not ready within {WAIT_S} s")
        time.sleep(0.1)  # polling interval of the readiness probe
    yield url
    app.state.wrench.console_jobs.close()
    server.should_exit = True
    thread.join(30)


@pytest.fixture(scope="module")
def shots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = os.environ.get("WRENCH_TEST_ARTIFACTS")
    out = Path(base) / "console" if base else tmp_path_factory.mktemp("console-screenshots")
    out.mkdir(parents=True, exist_ok=True)
    print(f"console screenshots in {out}")
    return out


@pytest.fixture(scope="module")
def browser(service_url: str):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                "--window-size=1280,800", "--hide-scrollbars"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(WAIT_S)
    yield driver
    driver.quit()


def _wait(driver, condition, what: str, timeout: float = WAIT_S):
    from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException, TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait

    # the page redraws its tables: an element found a moment ago may be gone; the next poll finds the new one
    wait = WebDriverWait(driver, timeout, poll_frequency=0.2,
                         ignored_exceptions=(NoSuchElementException, StaleElementReferenceException))
    try:
        return wait.until(lambda d: condition(d))
    except TimeoutException:
        raise AssertionError(f"{what}: not seen within {timeout:g} s") from None


def _shot(driver, shots: Path, name: str, doc: bool = False) -> None:
    path = shots / f"{name}.png"
    driver.save_screenshot(str(path))
    if doc and os.environ.get("WRENCH_DOCS_SCREENSHOTS") == "1":
        DOCS_IMAGES.mkdir(parents=True, exist_ok=True)
        shutil.copy(path, DOCS_IMAGES / f"console-{name}.png")


def _open(driver, url: str, view: str = "registry") -> None:
    driver.get("about:blank")  # a new load: the same page with another #view would only scroll
    driver.get(f"{url}/ui/#{view}")
    _wait(driver, lambda d: d.find_element("tag name", "body").get_attribute("data-ready") == "1", "page ready")


def _active_cell(driver, robot: str) -> str:
    return driver.find_element("css selector", f"#robots tr[data-robot={robot}] .active-version").text


def test_registry_table_and_version_switch_with_the_token(browser, service_url, shots) -> None:
    from selenium.webdriver.common.by import By

    _open(browser, service_url)
    robots = {tr.get_attribute("data-robot") for tr in browser.find_elements(By.CSS_SELECTOR, "#robots tbody tr")}
    assert robots == {"iiwa7", "ur5"}
    assert _active_cell(browser, "iiwa7") == "pfem-1"
    _wait(browser, lambda d: d.find_elements(By.CSS_SELECTOR, "#versions tr[data-version=pfem-1] .badge.ok"),
          "ACTIVE badge on pfem-1")
    _shot(browser, shots, "registry", doc=True)
    # without the token the page says so and changes nothing
    browser.find_element(By.CSS_SELECTOR, "#versions tr[data-version=dls-1] button").click()
    _wait(browser, lambda d: "token" in d.find_element(By.ID, "notice").text, "the token is asked for")
    assert httpx.get(f"{service_url}/v1/robots").json()["robots"][0]["version"] == "pfem-1"
    browser.find_element(By.ID, "token").send_keys(TOKEN)
    browser.find_element(By.CSS_SELECTOR, "#versions tr[data-version=dls-1] button").click()
    _wait(browser, lambda d: _active_cell(d, "iiwa7") == "dls-1", "iiwa7 active version dls-1 in the table")
    active = {r["id"]: r["version"] for r in httpx.get(f"{service_url}/v1/robots").json()["robots"]}
    assert active["iiwa7"] == "dls-1"
    browser.find_element(By.ID, "rollback").click()
    _wait(browser, lambda d: _active_cell(d, "iiwa7") == "pfem-1", "rolled back to pfem-1")
    history = browser.find_element(By.ID, "history").text
    assert "rollback → pfem-1" in history and "activate → dls-1" in history


def test_keyboard_moves_between_views(browser, service_url) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    _open(browser, service_url)
    browser.find_element(By.ID, "tab-registry").send_keys(Keys.ARROW_RIGHT)
    assert browser.switch_to.active_element.get_attribute("id") == "tab-live"
    assert browser.find_element(By.ID, "view-live").is_displayed()
    assert not browser.find_element(By.ID, "view-registry").is_displayed()
    browser.switch_to.active_element.send_keys(Keys.END)
    assert browser.switch_to.active_element.get_attribute("id") == "tab-recordings"
    assert browser.find_element(By.ID, "view-recordings").is_displayed()


def _count(driver, name: str) -> int:
    from selenium.webdriver.common.by import By

    cells = driver.find_elements(By.CSS_SELECTOR, f'#live-counts dd[data-count="{name}"]')
    text = cells[0].text if cells else ""
    return int(text) if text.isdigit() else -1


def test_twin_session_updates_live_with_units_and_frame(browser, service_url, shots) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    _open(browser, service_url, "live")
    Select(browser.find_element(By.ID, "twin-robot")).select_by_value("iiwa7")
    duration = browser.find_element(By.ID, "twin-duration")
    duration.clear()
    duration.send_keys("120")
    browser.find_element(By.ID, "twin-start").click()
    _wait(browser, lambda d: _count(d, "cycles") > 0, "the twin's first cycles")
    first = _count(browser, "cycles")
    _wait(browser, lambda d: _count(d, "cycles") > first + 100, "the cycle count moving on")
    canvases = browser.find_elements(By.CSS_SELECTOR, "#charts canvas")
    labels = [c.get_attribute("aria-label") for c in canvases]
    assert len(canvases) == 7
    assert all("flange frame" in lab for lab in labels[:6]), labels
    assert "f_x (N)" in labels[0] and "m_z (N·m)" in labels[5] and "latency (ms)" in labels[6]
    assert all("time (s)" in lab for lab in labels)
    status = browser.find_element(By.ID, "live-status").text
    assert "frame flange" in status and "model pfem-1" in status
    # read in one script: the page redraws the badges at every poll
    obs = browser.execute_script("return [...document.querySelectorAll('#observability .badge')].map("
                                 "(b) => [b.dataset.axis, b.textContent])")
    assert [a for a, _ in obs] == ["f_x", "f_y", "f_z", "m_x", "m_y", "m_z"]
    assert all(text.endswith(" yes") for _, text in obs), obs  # a 7-joint arm away from singularity sees all six
    # enough samples for a readable plot, then the picture
    _wait(browser, lambda d: d.execute_script("return samples.length") >= 100, "four seconds of samples drawn")
    # the plot has ink: the estimate's colour is on the f_x canvas
    ink = browser.execute_script("""
        const c = document.querySelector('#charts canvas'); const g = c.getContext('2d');
        const d = g.getImageData(0, 0, c.width, c.height).data; let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0) n++; return n;""")
    assert ink > 1000
    _shot(browser, shots, "live", doc=True)
    browser.set_window_size(820, 1180)  # a tablet held upright
    try:
        _wait(browser, lambda d: d.execute_script(
            "return document.documentElement.scrollWidth <= window.innerWidth"), "no sideways scrolling at 820 px")
        _shot(browser, shots, "live-tablet", doc=True)
    finally:
        browser.set_window_size(1280, 800)
    browser.execute_cdp_cmd("Emulation.setEmulatedMedia",
                            {"features": [{"name": "prefers-color-scheme", "value": "dark"}]})
    try:
        _wait(browser, lambda d: d.execute_script(
            "return getComputedStyle(document.body).backgroundColor") == "rgb(21, 23, 25)", "the dark scheme")
        browser.execute_script("redrawCharts()")
        _shot(browser, shots, "live-dark", doc=True)
    finally:
        browser.execute_cdp_cmd("Emulation.setEmulatedMedia", {"features": []})
    browser.find_element(By.ID, "twin-stop").click()
    job = browser.execute_script("return watched")
    _wait(browser, lambda d: httpx.get(f"{service_url}/ui/api/jobs/{job}").json()["state"] == "stopped",
          "the twin stopped")


def test_upload_diagnose_and_open_the_report_then_eval(browser, service_url, shots, recording) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    _open(browser, service_url, "recordings")
    browser.find_element(By.ID, "rec-file").send_keys(str(recording))
    Select(browser.find_element(By.ID, "diag-robot")).select_by_value("iiwa7")
    browser.find_element(By.ID, "diag-start").click()
    link = _wait(browser, lambda d: (lambda a: a if a.is_displayed() else None)(d.find_element(By.ID, "diag-report")),
                 "the link to the diagnosis report")
    assert "done" in browser.find_element(By.ID, "diag-status").text
    assert float(browser.find_element(By.ID, "diag-progress").get_attribute("value")) == 1.0
    Select(browser.find_element(By.ID, "eval-model")).select_by_value("iiwa7")
    browser.find_element(By.ID, "eval-start").click()
    _wait(browser, lambda d: d.find_element(By.ID, "eval-plot").is_displayed() and d.execute_script(
        "const i = document.getElementById('eval-plot'); return i.complete && i.naturalWidth > 0"), "the eval plot")
    rows = browser.find_elements(By.CSS_SELECTOR, "#eval-scores tbody tr")
    assert len(rows) == 6
    assert "flange" in browser.find_element(By.CSS_SELECTOR, "#eval-scores caption").text
    _shot(browser, shots, "recordings", doc=True)
    main = browser.current_window_handle
    link.click()
    _wait(browser, lambda d: len(d.window_handles) == 2, "the report's window")
    browser.switch_to.window([h for h in browser.window_handles if h != main][0])
    try:
        _wait(browser, lambda d: d.current_url.endswith("/report.html") and d.execute_script(
            "return document.readyState") == "complete", "the report loaded")
        assert browser.find_elements(By.TAG_NAME, "h1") or browser.find_elements(By.TAG_NAME, "h2")
        assert "iiwa7" in browser.page_source
        _shot(browser, shots, "report", doc=True)
    finally:
        browser.close()
        browser.switch_to.window(main)
