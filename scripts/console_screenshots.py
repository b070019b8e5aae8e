"""Screenshots of the console over the shipped models (docs/images/console-shipped-*.png, for docs/console.md).

The browser tests take theirs over the small test registry; these show the shipped bundles: the registry view
of iiwa7 with its benchmark figures and provenance, and a twin session of iiwa7 answered by its active model.
Read-only (no token: registry writes are off). Needs chromium, chromium-driver and selenium (the dev extra).

    .venv/bin/python scripts/console_screenshots.py [--out docs/images] [--seconds 8]
"""

from __future__ import annotations

import argparse
import shutil
import socket
import threading
import time
from pathlib import Path

import httpx
import uvicorn
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select, WebDriverWait

from service.api.app import create_app
from service.api.settings import Settings

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--seconds", type=float, default=8.0, help="seconds of twin session before the picture")
    args = ap.parse_args()
    chromium, driver_path = shutil.which("chromium"), shutil.which("chromedriver")
    if chromium is None or driver_path is None:
        raise SystemExit("error: install chromium and chromium-driver (apt-get install chromium chromium-driver)")
    app = create_app(Settings(registry=ROOT / "models", token=None, grpc_port=None))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1280,800",
                "--hide-scrollbars"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=opts)
    wait = WebDriverWait(driver, 180, poll_frequency=0.2)
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        driver.get(f"{url}/ui/#registry")
        wait.until(lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-ready") == "1")
        driver.find_element(By.CSS_SELECTOR, "#robots tr[data-robot=iiwa7] button").click()
        wait.until(lambda d: d.find_element(By.ID, "detail-title").text.startswith("iiwa7"))
        driver.execute_script("const row = document.querySelector('#versions tr:has(.badge.ok)');"
                              "row.querySelector('details').open = true;"
                              "document.getElementById('detail-title').scrollIntoView()")
        driver.save_screenshot(str(args.out / "console-shipped-registry.png"))
        driver.find_element(By.ID, "tab-live").click()
        Select(driver.find_element(By.ID, "twin-robot")).select_by_value("iiwa7")
        driver.find_element(By.ID, "twin-start").click()
        n = int(args.seconds * 25)
        wait.until(lambda d: d.execute_script("return samples.length") >= n)
        driver.save_screenshot(str(args.out / "console-shipped-live.png"))
        driver.find_element(By.ID, "twin-stop").click()
    finally:
        driver.quit()
        app.state.wrench.console_jobs.close()
        server.should_exit = True
    print(f"wrote {args.out}/console-shipped-registry.png and console-shipped-live.png")


if __name__ == "__main__":
    main()
