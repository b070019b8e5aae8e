"""The load test's own figures against a known artificial delay, and the demo / loadtest commands end to end."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest
from clienttestlib import DELAY_MS
from typer.testing import CliRunner

from clients.loadtest import LoadTester, check_loopback, find_listener_pid, parse_sessions
from service.cli import app

D_US = DELAY_MS * 1000


def test_loadtest_figures_against_a_known_delay(service):
    """Behind a DELAY_MS delay every round trip is at least the delay: at 50 Hz (20 ms) every sample misses its
    deadline, p99 is over the period and the search finds no N. Only these lower bounds hold on any machine; how
    close the figures come to the delay (the same run with and without it) is measured by the delay check of
    benchmarks/bench_loadtest.py, where a loaded machine is reported instead of failing a test."""
    service.set_delay(DELAY_MS)
    try:
        fast = LoadTester(service.url, "heavy6", 50.0, server_pid=service.pid)
        r = fast.run(1, 0.6)
        found = fast.find_max_sessions(limit=4, probe_s=0.4)
    finally:
        service.set_delay(0)
    assert r.expected == r.sent == 30 and r.drops == 0 and r.reconnects == 0 and r.rejected == 0
    assert 0 < r.answered <= r.expected and r.missing == r.expected - r.answered and r.rtt_us.size == r.answered
    assert r.rtt_us.min() >= D_US and r.median_us >= D_US and r.max_us >= r.p999_us >= r.p99_us >= D_US
    assert r.deadline_misses == r.expected and not r.p99_under_period
    assert r.server_cpu_pct is not None and r.server_cpu_us_per_sample > 0
    assert r.version == "pfem-1" and r.kind == "jacobian"
    assert found[0] == 0 and [p.sessions for p in found[1]] == [1]


def test_max_sessions_search():
    """Doubling from 1 while p99 holds, then bisecting between the last N that held and the first that did not."""
    capacity = 5
    tester = LoadTester.__new__(LoadTester)  # the search only: runs answered by a stand-in for the service
    tester.run = lambda n, probe_s: SimpleNamespace(sessions=n, p99_under_period=n <= capacity, missing=0)
    n, probes = tester.find_max_sessions(limit=16, probe_s=0.1)
    assert n == capacity and [p.sessions for p in probes] == [1, 2, 4, 8, 6, 5]
    n, probes = tester.find_max_sessions(limit=4, probe_s=0.1)
    assert n == 4 and [p.sessions for p in probes] == [1, 2, 4]  # every N up to the limit holds
    n, probes = tester.find_max_sessions(limit=16, probe_s=0.1, max_probes=3)
    assert n == 4 and [p.sessions for p in probes] == [1, 2, 4]  # bounded: the best N within max_probes
    tester.run = lambda n, probe_s: SimpleNamespace(sessions=n, p99_under_period=True, missing=int(n > 2))
    assert tester.find_max_sessions(limit=8, probe_s=0.1)[0] == 2  # a sample never answered fails the probe


def test_loadtest_helpers():
    assert parse_sessions("1, 8,max") == [1, 8, "max"]
    with pytest.raises(ValueError):
        parse_sessions("0")
    check_loopback("http://127.0.0.1:8000")
    check_loopback("http://localhost:1")
    with pytest.raises(ValueError, match="loopback"):
        check_loopback("http://10.1.2.3:8000")


def test_find_listener_pid(service):
    assert find_listener_pid(service.port) in (service.pid, None)  # None where /proc/*/fd is not readable


def test_loadtest_command(service, tmp_path):
    out = tmp_path / "lt.json"
    res = CliRunner().invoke(app, ["loadtest", "--robot", "heavy6", "--sessions", "max", "--rate", "20",
                                   "--duration", "0.5", "--url", service.url, "--limit", "1", "--probe", "0.4",
                                   "--json", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert data["robot"] == "heavy6" and data["rate_hz"] == 20 and data["transport"] == "ws"
    # Whether one session holds p99 under 50 ms is the machine's speed: every outcome is checked for what it
    # implies. The probe found N = 1 or 0; N = 1 is confirmed by a full run, which may still fail under load.
    assert data["search_found"] in (0, 1) and [r["sessions"] for r in data["search"]] == [1]
    assert [r["sessions"] for r in data["runs"]] == ([1] if data["search_found"] else [])
    assert data["max_sessions"] == int(bool(data["runs"]) and data["runs"][0]["p99_under_period"])
    held = data["max_sessions"] == 1
    assert data["verdict"].startswith("largest N with p99 under" if held else "no N keeps p99 under"), data
    assert not data["runs"] or out.with_suffix(".png").stat().st_size > 1000  # the runs' histogram
    assert ("largest N" if held else "no N keeps") in res.output


def test_loadtest_command_http(service, tmp_path):
    out = tmp_path / "http.json"
    res = CliRunner().invoke(app, ["loadtest", "--robot", "iiwa7", "--sessions", "1", "--rate", "20", "--duration",
                                   "0.5", "--url", service.url, "--http", "--json", str(out)])
    assert res.exit_code == 0, res.output
    run = json.loads(out.read_text())["runs"][0]
    # every due sample is sent or, with max_in_flight requests busy, dropped and counted; answered ones are sent
    assert run["transport"] == "http" and run["sent"] + run["drops"] == run["expected"] == 10
    assert 0 < run["answered"] <= run["sent"]


@pytest.mark.parametrize("robot", ["iiwa7", "heavy6"])
def test_demo_command(service, tmp_path, robot):
    png = tmp_path / f"{robot}.png"
    res = CliRunner().invoke(app, ["demo", "--robot", robot, "--url", service.url, "--duration", "0.6", "--no-live",
                                   "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert "RMSE" in res.output and png.stat().st_size > 5000
    assert "pfem-1" in res.output


def test_demo_without_a_service():
    res = CliRunner().invoke(app, ["demo", "--url", "http://127.0.0.1:9", "--duration", "1", "--no-live"])
    assert res.exit_code == 2 and "no wrench service answers" in res.output
