"""A service restart mid-session: the adapters reconnect, report the gap, and the controllers never wait.

Every step waits for what it needs to see (the sessions answering, the outage judged, the new service ready,
answers again), bounded only by clienttestlib.WAIT_S, so a slow start of the new process (seconds on a loaded
machine) changes how long the test takes, not what it checks.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from clienttestlib import LOSSLESS, WAIT_S, StepLog, drive_in_thread, recording, running, wait_for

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


def _after_gap(adapter, out) -> bool:
    """The output answers a sample sent after the adapter's first gap."""
    gaps = adapter.gaps
    if not gaps or out.answered_seq is None or gaps[0].last_seq is None:
        return False
    return bool(out.answered_seq > gaps[0].last_seq)


def test_service_restart_mid_session(registry):
    port = free_port()
    first = ServerProcess(registry=registry, port=port, startup_timeout_s=WAIT_S)
    first.start()
    second = ServerProcess(registry=registry, port=port, startup_timeout_s=WAIT_S)
    heavy = StepLog(Heavy6Adapter(first.url, deadline_s=LOSSLESS))
    iiwa = StepLog(IiwaAdapter(first.url, deadline_s=LOSSLESS))
    lib = StreamClient(first.url, "iiwa7", framing="msgpack", timeout=30.0)
    stop = threading.Event()
    try:
        lib.open()
        assert lib.estimate({"q": Q, "tau": TAU}).wrench.force_norm > 1.0
        lib.tare()  # a tare on the old session: carried over the resume as a client-side offset
        with running(heavy.adapter), running(iiwa.adapter):
            assert heavy.info is not None and iiwa.info is not None, (heavy.problem, iiwa.problem)
            old = {heavy: heavy.info.session_id, iiwa: iiwa.info.session_id}
            drives = {log: drive_in_thread(log, recording(log.robot), stop) for log in (heavy, iiwa)}
            for log in (heavy, iiwa):  # the sessions work before the crash
                log.wait_for("answered before the crash", lambda t0, t1, o: o.answered_seq is not None)
            t_kill = time.monotonic()
            first.kill()  # a crash: connections reset, no goodbye
            for log in (heavy, iiwa):  # each controller has stepped with every answer older than hold_s
                hold = log.policy.hold_s
                log.wait_for("judged hold_s after the crash", lambda t0, t1, o, h=hold: t0 > t_kill + h)
            t_launch = time.monotonic()
            second.start()  # the same port, a fresh process; returns once it answers /readyz
            t_up = time.monotonic()
            for log in (heavy, iiwa):
                log.wait_for("answering after the gap", lambda t0, t1, o, a=log: t0 > t_up and _after_gap(a, o))
            heavy.wait_for("fresh after the restart", lambda t0, t1, o: t0 > t_up and o.status == "fresh")
            stop.set()
            for thread, _ in drives.values():
                thread.join(WAIT_S)
        wait_for("the library stream resumed", lambda: lib.stream.state == "open")
        resumed = lib.estimate({"q": Q, "tau": TAU})
    finally:
        stop.set()
        lib.close()
        first.kill()
        second.stop()
    assert lib.stream.reconnects == 1 and len(lib.gaps) == 1 and lib.gaps[0].tare_restored
    assert resumed.tared and np.allclose(resumed.wrench.as_array(), 0.0, atol=1e-9), resumed
    for log, (_, box) in drives.items():
        adapter, run = log.adapter, box["run"]
        assert run.n == len(log.items) > 0  # the control loop ran through the outage, one output per cycle
        assert adapter.total_reconnects >= 1 and len(adapter.gaps) == 1, (adapter.gaps, adapter.problem)
        gap = adapter.gaps[0]
        assert gap.old_session == old[log] and gap.new_session is not None  # ids restart with the new process
        assert gap.old_version == gap.new_version == "pfem-1" and gap.reconnect_attempts >= 1
        assert gap.n_samples > 0 and gap.first_seq is not None and gap.last_seq >= gap.first_seq
        # the gap covers the outage: lost after the crash, closed by an answer of the new process
        assert gap.started >= t_kill and gap.started + gap.duration_s > t_launch, (gap, t_kill, t_launch)
        hold = adapter.policy.hold_s
        # judged after every answer was older than hold_s, before the new process existed: invalid, never zero
        down = [o for t0, t1, o in log.items if t0 > t_kill + hold and t1 < t_launch]
        assert down and all(o.status == "invalid" and o.wrench is None for o in down)
        assert all(o.stop == (adapter.policy.on_invalid == "stop") for o in down)
        before = [o for t0, t1, o in log.items if t1 < t_kill]
        assert any(o.answered_seq is not None for o in before)
