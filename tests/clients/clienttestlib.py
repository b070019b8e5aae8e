"""Helpers of the client tests (a uniquely named module: test folders share one import namespace)."""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from clients.adapters.base import SafePolicy
from clients.sim import ControllerRun, SimulatedController, contact_start, payload_of, twin_recording

REPO = Path(__file__).resolve().parents[2]
DELAY_MS = 40.0  # the slow service's artificial delay
#: Bounds a failure only: every wait returns as soon as its condition holds; a loaded machine takes longer, a
#: test never assumes how long (how long things take is measured by benchmarks/, not asserted here).
WAIT_S = 120.0
#: The hello's deadline_s of sessions whose answers a test checks: none, every sample answered in order. Which
#: samples a deadline session answers depends on the machine's speed (tests/api/test_api_realtime.py tests that).
LOSSLESS = 0.0
TOKEN = "clients-test-token"
TOOL_GRAVITY = REPO / "models" / "lwr4" / "tool-gravity-1" / "manifest.json"
_RECORDINGS: dict[str, Any] = {}


def copy_registry(dest: Path, active: dict[str, str] | None = None) -> Path:
    """A copy of the shipped bundles with every robot's ACTIVE set to pfem-1 (or `active`'s version).

    A robot without a pfem-1 bundle (the continuum robot: a sequence model only) keeps its shipped ACTIVE.
    """
    src = REPO / "models"
    for robot_dir in sorted(p for p in src.iterdir() if p.is_dir()):
        for version in robot_dir.iterdir():
            if version.is_dir() and (version / "manifest.json").exists():
                shutil.copytree(version, dest / robot_dir.name / version.name)
        if (dest / robot_dir.name).exists():
            default = "pfem-1" if (robot_dir / "pfem-1").is_dir() else (robot_dir / "ACTIVE").read_text().strip()
            (dest / robot_dir.name / "ACTIVE").write_text((active or {}).get(robot_dir.name, default) + "\n")
    return dest


def recording(robot: str) -> Any:
    if robot not in _RECORDINGS:
        _RECORDINGS[robot] = twin_recording(robot)
    return _RECORDINGS[robot]


class StepLog:
    """An adapter seen by its controller: every step's output with time.monotonic() just before and after it.

    The simulated controller steps this instead of the adapter (everything else is the adapter's). An output
    was judged between its two times, so "judged after t" and "judged before t" are exact, however late the
    control thread runs.
    """

    def __init__(self, adapter: Any):
        self.adapter = adapter
        self.items: list[tuple[float, float, Any]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.adapter, name)

    def step(self, state: Any) -> Any:
        t0 = time.monotonic()
        out = self.adapter.step(state)
        self.items.append((t0, time.monotonic(), out))
        return out

    @property
    def outputs(self) -> list[Any]:
        return [out for _, _, out in self.items]

    def wait_for(self, what: str, pred: Callable[[float, float, Any], bool], timeout_s: float = WAIT_S) -> Any:
        """Wait until an output satisfies pred(t_before, t_after, output); returns that output."""
        deadline = time.monotonic() + timeout_s
        i = 0
        while True:
            n = len(self.items)
            for t0, t1, out in self.items[i:n]:
                if pred(t0, t1, out):
                    return out
            i = n
            if time.monotonic() > deadline:
                raise AssertionError(f"no output {what} within {timeout_s:g} s ({n} steps)")
            time.sleep(0.02)


def wait_for(what: str, condition: Callable[[], bool], timeout_s: float = WAIT_S) -> None:
    """Poll `condition` until it holds; fail after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        time.sleep(0.02)


def untimed(policy: SafePolicy) -> SafePolicy:
    """The policy with fresh/hold windows no machine can miss: every answer is used when it comes.

    For the tests of what the answers are; the judgement by age is tested without a network
    (test_judgement_fresh_stale_invalid_and_contact_levels) and the real round trips are measured by benchmarks.
    """
    return dataclasses.replace(policy, fresh_s=WAIT_S, hold_s=WAIT_S)


@contextlib.contextmanager
def running(adapter: Any) -> Iterator[Any]:
    """The adapter started, with its first session open (waited for), stopped afterwards."""
    adapter.start(wait_s=WAIT_S)
    try:
        yield adapter
    finally:
        adapter.stop()


def drive(adapter: Any, rec: Any, until: Callable[[Any], bool], start_s: float | None = None,
          stop: threading.Event | None = None, max_s: float = 60.0) -> ControllerRun:
    """Replay `rec` through `adapter` at its rate until until(output) holds (or `stop` is set).

    max_s bounds a failure: a run that reaches it raises instead of returning.
    """
    stop = stop or threading.Event()
    done: list[bool] = []

    def on_tick(k: int, row: int, out: Any) -> None:
        if until(out):
            done.append(True)
            stop.set()

    ctl = SimulatedController(adapter, rec, start_s=contact_start(rec) if start_s is None else start_s)
    run = ctl.run(max_s, stop=stop, on_tick=on_tick)
    if not stop.is_set():
        raise AssertionError(f"{getattr(adapter, 'robot', adapter)}: the condition to stop did not hold within "
                             f"{max_s:g} s of control loop ({run.n} cycles)")
    return run


def drive_in_thread(adapter: Any, rec: Any, stop: threading.Event) -> tuple[threading.Thread, dict]:
    """`drive` in a thread until `stop` is set."""
    box: dict[str, Any] = {}

    def body() -> None:
        box["run"] = drive(adapter, rec, lambda out: False, stop=stop, max_s=WAIT_S)

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    return thread, box


__all__ = ["DELAY_MS", "LOSSLESS", "REPO", "TOKEN", "TOOL_GRAVITY", "WAIT_S", "StepLog", "copy_registry", "drive",
           "drive_in_thread", "payload_of", "recording", "running", "untimed", "wait_for"]
