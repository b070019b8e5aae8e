"""Simulated controllers: the digital twin, or a recording, replayed in real time at the robot's rate.

A `SimulatedController` is what a real robot's control loop would be to an adapter: every period it takes the
next state message (the adapter's own message type, built from a recording's rows), calls `adapter.step` and
keeps what came back, with the true wrench beside it. The recording comes from the digital twin
(`twin_recording`: the robot's scenario with contact, generated in a second or so) or from a file
(`load_recording`: replayed as recorded). Rows are picked by time at the controller's rate (a zero-order hold),
so a recording at another rate replays at its own speed.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clients.adapters.base import Adapter, AdapterOutput

#: The twin scenario each robot's demo and load test replay, with its size n and keyword overrides.
SCENARIOS: dict[str, tuple[str, int, dict[str, Any]]] = {
    "iiwa7": ("excitation", 1, {"contact_fraction": 1.0}),
    "iiwa14": ("excitation", 1, {"contact_fraction": 1.0}),
    "panda": ("excitation", 1, {"contact_fraction": 1.0}),
    "ur5": ("excitation", 1, {"contact_fraction": 1.0}),
    "psm": ("excitation", 1, {"contact_fraction": 1.0}),
    "heavy6": ("heavy-payload", 1, {"payloads_kg": (300.0,), "contact_repetitions": 1}),
    "lwr4": ("tool-gravity", 2, {}),
    "continuum": ("continuum", 60, {}),
}
STATUS_CODES = {"fresh": 0, "stale": 1, "invalid": 2}
#: The twin plays the real robot: its `@realistic` effects (friction, sensor errors, ...) unless told otherwise,
#: because on the ideal model every estimator looks exact and the comparison tells nothing.
DEFAULT_EFFECTS = "@realistic"
IDEAL = ("none", "ideal")


def twin_recording(robot: str, *, scenario: str | None = None, n: int | None = None, seed: int = 0,
                   effects: str | None = DEFAULT_EFFECTS) -> Any:
    """A recording of `robot` from the digital twin: its default scenario (SCENARIOS) unless one is named.

    `effects` is an effect spec of the twin (`wrench sim --effects`); "none" (or "ideal", or None) is the ideal
    model.

    Cached (recordings are read-only): the same arguments give the same object.
    """
    return _twin_recording(robot, scenario, n, seed, effects)


@functools.lru_cache(maxsize=8)
def _twin_recording(robot: str, scenario: str | None, n: int | None, seed: int, effects: str | None) -> Any:
    from service.sim.scenarios import get_scenarios

    name, default_n, kw = SCENARIOS.get(robot, ("excitation", 1, {"contact_fraction": 1.0}))
    if scenario is not None and scenario != name:
        name, kw = scenario, {}
    scenarios = get_scenarios()
    if name not in scenarios:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(scenarios)}")
    sc = scenarios[name]
    if robot == "continuum":
        spec = "ideal" if effects is None or effects.strip().lower() in IDEAL else effects
        return sc.generate(None, n or default_n, seed, spec, lambda done, total: None)  # type: ignore[arg-type]
    from service.robots import get_robot
    from service.sim.effects import parse_effects

    r = get_robot(robot)
    ideal = effects is None or effects.strip().lower() in IDEAL or not effects.strip()
    effect_list = () if ideal else parse_effects(effects, r)
    fn: Callable[..., Any] = sc.generate
    if kw:
        import inspect

        accepted = inspect.signature(fn).parameters
        kw = {k: v for k, v in kw.items() if k in accepted}
        return fn(r, n or default_n, seed, effect_list, lambda done, total: None, **kw)
    return fn(r, n or default_n, seed, effect_list, lambda done, total: None)


def contact_start(rec: Any) -> float:
    """A start time (s) where the recording's contact begins (its first contact sample), else its start."""
    i = None
    for name in ("x_phase", "x_contact"):
        col = rec.extra.get(name)
        if col is not None and np.any(col > 0):
            i = int(np.argmax(col > 0))
            break
    if i is None and rec.wrench is not None:
        mag = np.linalg.norm(rec.wrench, axis=1)
        if np.any(mag > 0):
            i = int(np.argmax(mag > 0))
    if i is None:
        return float(rec.t[0])
    episode = np.asarray(rec.episode)
    first = int(np.argmax(episode == episode[i]))  # stay inside the contact's episode
    return float(rec.t[max(first, i - 50)])


def payload_of(rec: Any) -> dict[str, Any] | None:
    """The payload a recording declares at its first row (for the adapter's hello), None when there is none."""
    if rec.load_mass is None or not float(rec.load_mass[0]) > 0:
        return None
    out: dict[str, Any] = {"load_mass": float(rec.load_mass[0])}
    if rec.load_com is not None:
        out["load_com"] = [float(x) for x in rec.load_com[0]]
    return out


@dataclass
class ControllerRun:
    """What a simulated controller saw, one row per cycle."""

    rate_hz: float
    t: np.ndarray  # controller time of each cycle (s from the start)
    rows: np.ndarray  # recording row replayed
    estimate: np.ndarray  # [n, 6], NaN where invalid
    truth: np.ndarray  # [n, 6], NaN where the recording has none
    status: np.ndarray  # 0 fresh, 1 stale, 2 invalid
    age_s: np.ndarray
    contact: list[str]
    stop: np.ndarray
    step_s: np.ndarray  # adapter.step duration (wall clock: includes the OS's preemptions and GIL waits)
    step_cpu_s: np.ndarray  # CPU time the control thread spent inside adapter.step
    late_s: np.ndarray  # cycle start after its due time
    outputs_last: AdapterOutput | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    def summary(self) -> dict[str, Any]:
        period = 1.0 / self.rate_hz
        fresh = self.status == 0
        ok = (self.status < 2) & np.all(np.isfinite(self.truth), axis=1)
        err = self.estimate[ok] - self.truth[ok]
        rmse = np.sqrt(np.mean(err ** 2, axis=0)).tolist() if err.size else [math.nan] * 6
        # Free motion: the cycles whose true wrench is zero (nothing touches the robot); contact: the others.
        free = np.all(self.truth[ok] == 0.0, axis=1)
        by_phase = {name: (np.sqrt(np.mean(err[rows] ** 2, axis=0)).tolist() if rows.any() else [math.nan] * 6)
                    for name, rows in (("free", free), ("contact", ~free))}
        step_us = self.step_s * 1e6
        return {
            "cycles": self.n, "fresh": int(fresh.sum()), "stale": int((self.status == 1).sum()),
            "invalid": int((self.status == 2).sum()), "stop": int(self.stop.sum()),
            "rmse": rmse, "rmse_free": by_phase["free"], "rmse_contact": by_phase["contact"],
            "answered_free": int(free.sum()), "answered_contact": int((~free).sum()),
            "step_median_us": float(np.median(step_us)) if self.n else math.nan,
            "step_p99_us": float(np.percentile(step_us, 99)) if self.n else math.nan,
            "step_max_us": float(step_us.max()) if self.n else math.nan,
            "steps_over_period": int((self.step_s > period).sum()),
            "step_cpu_max_us": float(self.step_cpu_s.max() * 1e6) if self.n else math.nan,
            "late_cycles": int((self.late_s > period).sum()),
        }


class SimulatedController:
    """Replays a recording through an adapter in real time at the adapter's rate (its control loop)."""

    def __init__(self, adapter: Adapter[Any, Any], rec: Any, *, start_s: float | None = None, loop: bool = True):
        self.adapter = adapter
        self.rec = rec
        self.loop = loop
        truth = rec.wrench if rec.wrench is not None else np.full((rec.n_samples, 6), np.nan)
        self.truth = np.asarray(truth, dtype=float)
        t = np.asarray(rec.t, dtype=float)
        # one continuous timeline: the pauses between episodes (recordings leave seconds between them) removed
        dt = np.diff(t)
        step = float(np.median(dt)) if dt.size else 1.0 / adapter.rate
        dt = np.where((dt > 2.0 * step) | (dt <= 0), step, dt)
        self.t_rec = np.concatenate([[0.0], np.cumsum(dt)])
        first = 0 if start_s is None else int(np.clip(np.searchsorted(t, float(start_s)), 0, len(t) - 1))
        self.start = float(self.t_rec[first])
        # Row times and cycle times are sums of float periods: a cycle due at a row's time may land 1e-13 s before
        # it, which replayed the previous row again and skipped the next (one cycle in nine at 1 kHz).
        self._tolerance = 1e-6 * step
        self.latest: tuple[int, int, AdapterOutput] | None = None  # (cycle, row, output), for live displays

    def row_at(self, time_s: float) -> int:
        span = self.t_rec[-1] + (self.t_rec[1] - self.t_rec[0] if len(self.t_rec) > 1 else 0.0)
        x = self.start + time_s
        if self.loop and span > 0:
            x = x % span
        i = int(np.searchsorted(self.t_rec, x + self._tolerance, side="right")) - 1
        return min(max(i, 0), len(self.t_rec) - 1)

    def run(self, duration_s: float, *, stop: threading.Event | None = None,
            on_tick: Callable[[int, int, AdapterOutput], None] | None = None) -> ControllerRun:
        """The control loop: every period, step the adapter with the next state; bounded by duration_s."""
        adapter = self.adapter
        period = adapter.period
        n = max(1, int(round(duration_s * adapter.rate)))
        rows = np.array([self.row_at(k * period) for k in range(n)])
        est = np.full((n, 6), np.nan)
        status = np.full(n, 2, dtype=np.int8)
        age = np.full(n, np.inf)
        stops = np.zeros(n, dtype=bool)
        step_s = np.zeros(n)
        step_cpu = np.zeros(n)
        cpu = time.thread_time
        late_s = np.zeros(n)
        contact: list[str] = []
        uniq = np.unique(rows)  # only the rows this run replays become state messages
        states = dict(zip(uniq.tolist(), adapter.states_from_recording(self.rec, uniq.tolist()), strict=True))
        row_list = rows.tolist()
        perf = time.perf_counter
        t_start = perf() + 0.001
        out: AdapterOutput | None = None
        done = n
        for k in range(n):
            due = t_start + k * period
            delay = due - perf()
            if delay > 0:
                time.sleep(delay)
            row = row_list[k]
            c0 = cpu()
            t0 = perf()
            out = adapter.step(states[row])
            t1 = perf()
            step_cpu[k] = cpu() - c0
            step_s[k] = t1 - t0
            late_s[k] = t0 - due
            if out.wrench is not None:
                est[k] = out.wrench.as_tuple()
            status[k] = STATUS_CODES[out.status]
            age[k] = out.age_s
            stops[k] = out.stop
            contact.append(out.contact)
            self.latest = (k, row, out)
            if on_tick is not None:
                on_tick(k, row, out)
            if stop is not None and stop.is_set():
                done = k + 1
                break
        sl = slice(0, done)
        return ControllerRun(adapter.rate, np.arange(done) * period, rows[sl], est[sl], self.truth[rows[sl]],
                             status[sl], age[sl], contact, stops[sl], step_s[sl], step_cpu[sl], late_s[sl], out)
