"""A service restart mid-session: the adapters reconnect, report the gap, and the controllers never wait."""

from __future__ import annotations

import socket
import time

import numpy as np
from clienttestlib import drive_in_thread, recording

from clients.adapters import Heavy6Adapter, IiwaAdapter
from clients.server import ServerProcess
from clients.stream import StreamClient

# Behaviour only: the controllers' step times through the restart are measured by benchmarks/bench_restart.py
# (RESULTS.md "restart"), not asserted here, because a loaded machine stretches any wall-clock figure.

Q = [0.3, 0.6, -0.4, -1.2, 0.5, 0.8, 0.1]
TAU = [1.0, -20.0, 2.0, 6.0, -5.0, 1.5, 0.2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_service_restart_mid_session(registry):
    port = free_port()
    first = ServerProcess(registry=registry, port=port)
    first.start()
    second = ServerProcess(registry=registry, port=port)
    heavy, iiwa = Heavy6Adapter(first.url), IiwaAdapter(first.url)
    log_h: list = []
    log_i: list = []
    lib = StreamClient(first.url, "iiwa7", framing="msgpack", timeout=5.0)
    try:
        lib.open()
        assert lib.estimate({"q": Q, "tau": TAU}).wrench.force_norm > 1.0
        lib.tare()  # a tare on the old session: carried over the resume as a client-side offset
        with heavy, iiwa:
            assert heavy.info is not None and iiwa.info is not None
            old_h, old_i = heavy.info.session_id, iiwa.info.session_id
            th_h, box_h = drive_in_thread(heavy, recording("heavy6"), 6.5,
                                          lambda k, row, out: log_h.append((time.monotonic(), out)))
            th_i, box_i = drive_in_thread(iiwa, recording("iiwa7"), 6.5,
                                          lambda k, row, out: log_i.append((time.monotonic(), out)))
            time.sleep(0.8)
            t_kill = time.monotonic()
            first.kill()  # a crash: connections reset, no goodbye
            time.sleep(0.3)
            second.start()  # the same port, a fresh process (~2-3 s to load the bundles)
            t_up = time.monotonic()
            th_h.join(20)
            th_i.join(20)
        deadline = time.monotonic() + 10
        while lib.stream.state != "open" and time.monotonic() < deadline:
            time.sleep(0.05)
        resumed = lib.estimate({"q": Q, "tau": TAU})
    finally:
        lib.close()
        first.kill()
        second.stop()
    assert lib.stream.reconnects == 1 and len(lib.gaps) == 1 and lib.gaps[0].tare_restored
    assert resumed.tared and np.allclose(resumed.wrench.as_array(), 0.0, atol=1e-9), resumed
    for adapter, old, log, run in ((heavy, old_h, log_h, box_h["run"]), (iiwa, old_i, log_i, box_i["run"])):
        assert run.n == len(log) > 0  # the control loop ran through the outage, one output per cycle
        assert adapter.total_reconnects >= 1 and len(adapter.gaps) == 1, (adapter.gaps, adapter.problem)
        gap = adapter.gaps[0]
        assert gap.old_session == old and gap.new_session is not None  # ids restart with the new process
        assert gap.old_version == gap.new_version == "pfem-1" and gap.reconnect_attempts >= 1
        assert gap.n_samples > 0 and gap.first_seq is not None and gap.last_seq >= gap.first_seq
        assert gap.duration_s > t_up - t_kill - 0.5, (gap, t_up - t_kill)  # the gap covers the outage
        hold = adapter.policy.hold_s
        down = [out for t, out in log if t_kill + hold + 0.1 < t < t_up - 0.1]
        assert down and all(o.status == "invalid" and o.wrench is None for o in down)
        assert all(o.stop == (adapter.policy.on_invalid == "stop") for o in down)
        after = [out for t, out in log if t > t_up + 0.5]
        assert any(o.answered_seq is not None and o.answered_seq > gap.last_seq for o in after)  # answers again
        before = [out for t, out in log if t < t_kill]
        assert any(o.answered_seq is not None for o in before)  # the session worked before the crash
        if adapter is heavy:  # 50 Hz: the loaded test machine keeps up, the answers are mostly fresh again
            assert sum(o.status == "fresh" for o in after) > 0.5 * len(after), adapter.stats
