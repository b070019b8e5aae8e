"""Free-motion and contact error of a robot's models on the `wrench demo` scenario (the realistic twin).

What `wrench demo --robot ROBOT` replays (clients.sim.twin_recording: the robot's scenario, seed 0, `@realistic`
effects), replayed here without the network and the real-time clock: the same rows in the demo's order (from
where the contact begins, looping at the recording's end; `SimulatedController.row_at`), the same samples (the
robot adapter's `to_sample`, which for the iiwa differentiates qd from successive positions: FRI sends none),
one estimator session over them, as the service runs it. The demo's own summary also counts stale answers (a held
previous value); here every sample gets its own answer, so these are the model's errors without the transport's.

Free motion: the rows where the twin applies no contact (x_contact = 0, true wrench zero); contact: the others.
For every model: RMSE of f_x, f_y, f_z (N) on each set, and the median |M qdd + C qd| a static model ignores.

Models: each shipped bundle of the robot (the default marked), each static one also inertia-compensated
(`service.estimators.motion.InertiaCompensated`, settings {"dynamics": "nominal"}), and with --identified an
identified rigid-body + friction residual model fitted on free-motion excitation data of the realistic twin
(seeds other than the demo's).

Run: `python benchmarks/bench_free_motion.py [--robot iiwa7] [--duration 10] [--identified]`; results go to
benchmarks/RESULTS.md (section free-motion).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from results import command_line, write_section

from clients.adapters import get_adapter
from clients.sim import SimulatedController, contact_start, payload_of, twin_recording
from service.bundles.load import load_bundle
from service.bundles.registry import EMBEDDED_ROOT, Registry
from service.estimators.base import FLAG_DYNAMICS_IGNORED, Estimator, JointInputs
from service.estimators.motion import InertiaCompensated


def demo_samples(robot_id: str, duration_s: float, seed: int, effects: str) -> tuple[Any, np.ndarray, JointInputs]:
    """(recording, rows replayed [k], the adapter's samples as one time-ordered JointInputs batch)."""
    from service.robots import get_robot

    rec = twin_recording(robot_id, seed=seed, effects=effects)
    adapter = get_adapter(robot_id)("http://127.0.0.1:9", payload=payload_of(rec))  # never started: no traffic
    ctl = SimulatedController(adapter, rec, start_s=contact_start(rec))
    n = max(1, int(round(duration_s * adapter.rate)))
    rows = np.array([ctl.row_at(k * adapter.period) for k in range(n)])
    states = adapter.states_from_recording(rec, rows.tolist())
    samples = [adapter.to_sample(s) for s in states]
    robot = get_robot(robot_id)
    cols: dict[str, Any] = {c: np.array([s[c] for s in samples], dtype=float) for c in ("q", "qd", "tau", "cur")
                            if c in samples[0]}
    t = np.array([s["t"] for s in samples], dtype=float)
    inputs = JointInputs.build(robot, cols["q"], qd=cols.get("qd"), tau=cols.get("tau"), cur=cols.get("cur"),
                               gravity=rec.gravity[rows], t=t,
                               load_mass=None if rec.load_mass is None else rec.load_mass[rows],
                               load_com=None if rec.load_com is None else rec.load_com[rows])
    return rec, rows, inputs


def identified_model(robot_id: str, effects: str) -> Estimator:
    """The identified rigid-body + friction residual estimator, fitted on 12 free-motion excitation episodes."""
    from service.learning.train_residual import fit_identified, identified_estimator
    from service.robots import get_robot
    from service.sim.effects import parse_effects
    from service.sim.scenarios import get_scenarios, no_progress

    robot = get_robot(robot_id)
    train = get_scenarios()["excitation"].generate(robot, 12, 100, parse_effects(effects, robot), no_progress,
                                                   contact_fraction=0.0)
    return identified_estimator(robot, fit_identified(robot, train, seed=0), train)


def rmse(err: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(err**2, axis=0)) if err.size else np.full(err.shape[1], np.nan)


def least_cpu_us(calls: dict[str, Any], blocks: int = 30, block: int = 200) -> dict[str, float]:
    """Thread-CPU µs per call of each zero-argument callable: the least mean over blocks of `block` calls, the
    callables alternating block by block (CPU time and the least block: the machine's other jobs left out)."""
    best = dict.fromkeys(calls, np.inf)
    cpu = time.thread_time
    for _ in range(blocks):
        for key, fn in calls.items():
            t0 = cpu()
            for _ in range(block):
                fn()
            best[key] = min(best[key], (cpu() - t0) / block)
    return {k: v * 1e6 for k, v in best.items()}


def single_sample_cost(est: Estimator, inputs: JointInputs) -> dict[str, float]:
    """µs of one-sample `estimate` with qd (the motion check runs) and without, and of the check alone."""
    import pinocchio as pin

    from service.estimators.motion import MotionCheck

    one = inputs.slice(slice(100, 101))
    bare = JointInputs(**{**one.__dict__, "qd": None})
    check = MotionCheck(est.robot)
    model = est.robot.model.copy()
    data = model.createData()
    q, qd, qdd = one.q[0], one.qd[0], np.zeros(est.robot.dof)  # type: ignore[index]
    return least_cpu_us({"with": lambda: est.estimate(one), "without": lambda: est.estimate(bare),
                         "check": lambda: check.evaluate(one), "rnea": lambda: pin.rnea(model, data, q, qd, qdd)})


def live_demo(robot_id: str, url: str, duration_s: float, seed: int, effects: str) -> str:
    """One `wrench demo --no-live` run against a running service: its free-motion and contact RMSE, as a sentence."""
    import io

    from rich.console import Console

    from clients.demo import run_demo

    s = run_demo(robot_id, url, duration_s, seed=seed, effects=effects, live=False,
                 console=Console(file=io.StringIO()))

    def axes(key: str) -> str:
        return " / ".join(f"{v:.2f}" for v in s[key][:3])

    return (f"Live: `wrench demo --robot {robot_id} --no-live` against `wrench serve` (model {s['version']}, "
            f"{s['cycles']} cycles: {s['fresh']} fresh, {s['stale']} stale, {s['invalid']} invalid answers on this "
            f"loaded machine): RMSE f_x / f_y / f_z free motion {axes('rmse_free')} N ({s['answered_free']} "
            f"answers), in contact {axes('rmse_contact')} N ({s['answered_contact']} answers).")


def robot_section(robot_id: str, args: argparse.Namespace, timing: bool) -> str:
    """The table of one robot (and, with `timing`, the cost of the motion check; with --demo-url, the live run)."""
    rec, rows, inputs = demo_samples(robot_id, args.duration, args.seed, args.effects)
    truth = np.asarray(rec.wrench)[rows]
    free = np.asarray(rec.extra["x_contact"])[rows] == 0
    registry = Registry(EMBEDDED_ROOT)
    default = registry.active_version(robot_id)
    models: list[tuple[str, Estimator]] = []
    for version in [v.version for v in registry.versions(robot_id)]:
        bundle = load_bundle(EMBEDDED_ROOT / robot_id / version)
        est = bundle.estimator
        label = f"{version}{' (default)' if version == default else ''}"
        models.append((label, est))
        if not est.models_dynamics and not est.stateful:
            models.append((f"{version} + nominal M qdd + C qd (no friction)", InertiaCompensated(est)))
    if args.identified:
        models.append(("identified RBD + friction (residual)", identified_model(robot_id, args.effects)))
    lines = []
    for label, est in models:
        t0 = time.perf_counter()
        try:
            out = est.estimate(inputs)
        except Exception as exc:  # a model this robot's samples cannot feed (tool-gravity needs ft): say so
            lines.append(f"| {label} | {type(exc).__name__}: {str(exc)[:60]} | | | |")
            continue
        us = (time.perf_counter() - t0) / inputs.n_samples * 1e6
        err = out.wrench - truth
        f, c = rmse(err[free])[:3], rmse(err[~free])[:3]
        flagged = (out.flags[free] & FLAG_DYNAMICS_IGNORED) != 0
        ign = ("—" if out.dynamics_ignored is None else
               f"{np.median(out.dynamics_ignored[free]):.2f} ({100 * flagged.mean():.0f} %)")
        lines.append(f"| {label} | {f[0]:.2f} / {f[1]:.2f} / **{f[2]:.2f}** | {c[0]:.2f} / {c[1]:.2f} / {c[2]:.2f} "
                     f"| {ign} | {us:.0f} |")
    body = (f"### {robot_id}\n\n{inputs.n_samples} samples: {int(free.sum())} in free motion, "
            f"{int((~free).sum())} in contact.\n\n"
            "| model | free f_x / f_y / f_z | contact f_x / f_y / f_z | ignored | µs |\n|---|---|---|---|---|\n"
            + "\n".join(lines))
    if timing:
        costs = []
        for label, est in models:
            if label.split()[0] in ("pfem-1", "static-dnn-1") and "+" not in label:
                c = single_sample_cost(est, inputs)
                costs.append(f"{label.split()[0]} {c['without']:.1f} µs without qd, {c['with']:.1f} µs with qd; "
                             f"the check alone (`MotionCheck.evaluate`) {c['check']:.1f} µs, of which "
                             f"pinocchio.rnea {c['rnea']:.1f} µs")
        body += ("\n\nCost of the motion check (FLAG_DYNAMICS_IGNORED, `dynamics_ignored`) per single-sample "
                 "estimate, thread-CPU time, least of 30 blocks of 200 calls: " + "; ".join(costs) + ".")
    if args.demo_url:
        body += "\n\n" + live_demo(robot_id, args.demo_url, args.duration, args.seed, args.effects)
    return body


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", default="iiwa7", help="robot ids, comma-separated")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of the demo's control loop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--effects", default="@realistic")
    ap.add_argument("--identified", action="store_true", help="also fit and score an identified residual model")
    ap.add_argument("--demo-url", help="also run `wrench demo --no-live` against the service at this URL (its default "
                                       "model, real time, through the adapter) and record its summary")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    robots = [r.strip() for r in args.robot.split(",") if r.strip()]
    intro = (f"Each robot's `wrench demo --robot ROBOT` scenario (digital twin, seed {args.seed}, effects "
             f"{args.effects}), {args.duration:g} s at the adapter's rate from the contact's start. RMSE estimated - "
             "true wrench at the flange (N); ignored = median |M qdd + C qd| (N·m) in free motion as the static model "
             "reports it (`dynamics_ignored`; the adapters send no qdd, so C qd alone) and the share of free-motion "
             "samples flagged `dynamics_ignored`; µs = batch time per sample on this machine (shared, loaded). "
             "Compensated rows (`InertiaCompensated`) differentiate the adapter's qd in the session (low-pass 5 ms "
             "unless the bundle says otherwise); a bundle with settings `dynamics: nominal` (`-2` versions, "
             "`python -m service.bundles.compensated`) also takes out its identified joint friction. The identified "
             "residual model differentiates qd without a filter or a jump guard, so the replay's two qd "
             "discontinuities (first sample, loop) weigh on its RMSE.")
    body = intro + "\n\n" + "\n\n".join(robot_section(r, args, timing=(i == 0)) for i, r in enumerate(robots))
    print(body)
    if not args.no_write:
        write_section("free-motion", "Free-motion error on the demo scenarios", command_line(), body)


if __name__ == "__main__":
    main()
