"""Derive a moving-robot bundle from a static one: `python -m service.bundles.compensated --robot iiwa7 ...`.

A static model (PFEM/DLS, the static DNN) balances tau = g(q) - J^T F; on a moving robot its joints also carry
M(q) qdd + C(q, qd) qd and the drives' friction, which the static model takes for contact. The derived bundle is
the same model (same network file, gravity model, intervals) with the settings `"dynamics": "nominal"`: served as
`service.estimators.motion.InertiaCompensated`, it takes the nominal inertial torque and the joint friction
identified here out of the measured torque first.

Identification (`motion.fit_joint_friction`): free-motion excitation episodes of the digital twin (scenario
`excitation`, no contact, the robot's `@realistic` effects, seeds other than the demo's), with qd as the robot's
controller sends it (`--qd-from-q`: the backward difference of successive positions, what the iiwa's FRI client
does) and qdd from the runtime's own differentiator. The low-pass time constant of that differentiator is chosen
from `--filters` by the friction fit's residual on the same training data (the sum over joints of the residual
RMS, N·m), never on evaluation data.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from service.bundles.load import load_bundle
from service.bundles.registry import EMBEDDED_ROOT

TRAIN_SEED = 100


def training_inputs(robot: Any, n: int, seed: int, effects: str, qd_from_q: bool) -> tuple[Any, Any]:
    """(recording, JointInputs) of `n` free-motion excitation episodes of the twin."""
    from service.estimators.base import JointInputs
    from service.sim.effects import parse_effects
    from service.sim.scenarios import get_scenarios, no_progress

    kw: dict[str, Any] = {"contact_fraction": 0.0}  # the scenario's own keyword: free motion only
    rec = get_scenarios()["excitation"].generate(robot, n, seed, parse_effects(effects, robot), no_progress, **kw)
    qd = rec.qd
    if qd_from_q:  # backward difference per episode, 0 at each episode's first sample (as the client adapter)
        step = np.diff(rec.t)
        same = (np.diff(rec.episode) == 0) & (step > 0)
        qd = np.zeros_like(rec.q)
        qd[1:] = np.where(same[:, None], np.diff(rec.q, axis=0) / np.where(step > 0, step, 1.0)[:, None], 0.0)
    tau = rec.tau if rec.tau is not None else rec.cur * robot.sensing.current_to_torque
    inputs = JointInputs.build(robot, rec.q, qd=qd, tau=tau, gravity=rec.gravity, t=rec.t, load_mass=rec.load_mass,
                               load_com=rec.load_com)
    return rec, inputs


def identify(static: Any, rec: Any, inputs: Any, filters: list[float]) -> dict[str, Any]:
    """Friction and filter time constant: {"accel_filter_s", "friction", "residual_rms", "grid"}."""
    from service.estimators.motion import CompensationSettings, InertiaCompensated, fit_joint_friction

    grid = []
    for tc in filters:
        comp = InertiaCompensated(static, CompensationSettings(accel_filter_s=tc))
        episodes = np.asarray(rec.episode)
        qdd = np.concatenate([comp.session().acceleration(inputs.slice(episodes == e))
                              for e in np.unique(episodes)])
        friction, rms = fit_joint_friction(static, inputs, qdd)
        grid.append((float(rms.sum()), tc, friction, rms))
    total, tc, friction, rms = min(grid, key=lambda g: g[0])
    return {"accel_filter_s": tc, "friction": friction, "residual_rms": rms,
            "grid": {f"{g[1]:g}": round(g[0], 4) for g in grid}}


def main(argv: list[str] | None = None) -> int:
    from service.bundles.write import NetworkSource, provenance, write_bundle

    ap = argparse.ArgumentParser(prog="python -m service.bundles.compensated", description=__doc__.splitlines()[0])
    ap.add_argument("--robot", required=True)
    ap.add_argument("--base", required=True, help="the static bundle's version, e.g. static-dnn-1")
    ap.add_argument("--out", type=Path, required=True, help="the new bundle directory, e.g. models/iiwa7/static-dnn-2")
    ap.add_argument("--n", type=int, default=12, help="free-motion excitation episodes (10 s each)")
    ap.add_argument("--seed", type=int, default=TRAIN_SEED)
    ap.add_argument("--effects", default="@realistic")
    ap.add_argument("--qd-from-q", action="store_true", help="qd as the backward difference of q (FRI clients)")
    ap.add_argument("--filters", default="0.002,0.005,0.01,0.02", help="qdd low-pass time constants to choose from (s)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    try:
        filters = [float(x) for x in args.filters.split(",")]
    except ValueError:
        ap.error("--filters: comma-separated seconds, e.g. 0.005,0.01")
    base_dir = EMBEDDED_ROOT / args.robot / args.base
    base = load_bundle(base_dir)
    m = base.manifest
    if m.kind not in ("jacobian", "static-dnn") or m.settings.get("dynamics", "static") != "static":
        ap.error(f"{base_dir} is not a static bundle (kind {m.kind}); derive from a jacobian or static-dnn one")
    command = shlex.join(["python", "-m", "service.bundles.compensated", *(sys.argv[1:] if argv is None else argv)])
    rec, inputs = training_inputs(base.robot, args.n, args.seed, args.effects, args.qd_from_q)
    fit = identify(base.estimator, rec, inputs, filters)
    dt = float(f"{float(np.median(np.diff(rec.t))):.9g}")
    data = [f"wrench sim excitation --robot {args.robot} --n {args.n} --seed {args.seed} --effects '{args.effects}' "
            "(contact_fraction 0: free motion)"]
    settings = dict(m.settings) | {
        "dynamics": "nominal", "accel_filter_s": fit["accel_filter_s"], "dt": dt,
        "friction": fit["friction"].to_dict(), "static_base": args.base,
        "qd_in_training": "backward difference of q" if args.qd_from_q else "the recording's qd",
    }
    benchmarks = {"static_base": m.benchmarks,
                  "friction_fit": {"residual_rms_per_joint_Nm": [round(float(x), 4) for x in fit["residual_rms"]],
                                   "filter_grid_sum_residual_rms_Nm": fit["grid"]}}
    notes = (f"{args.base} served on the moving robot: tau - (M qdd + C qd) (nominal model) - identified Coulomb + "
             f"viscous joint friction goes into the static model; qdd from qd in the session (backward difference, "
             f"low-pass {fit['accel_filter_s']:g} s, chosen by the friction fit's residual). Network, gravity model "
             f"and intervals are {args.base}'s (intervals calibrated on static samples).")
    readme = (f"# {m.name}, inertia-compensated\n\n{notes}\n\nProduced by:\n\n    {command}\n\n"
              "Data:\n\n" + "\n".join(f"- {d}" for d in data) + "\n")
    path = write_bundle(
        args.out, name=f"{m.name}, inertia-compensated", version=args.out.name, robot=base.robot, kind=m.kind,
        provenance=provenance(command, data, args.seed, notes=notes), output_frame=m.output_frame,
        features=m.features, normaliser=m.normaliser, output_scale=m.output_scale, gravity=m.gravity,
        intervals=m.intervals, valid_ranges=m.valid_ranges, settings=settings, benchmarks=benchmarks,
        networks=[NetworkSource(nw.role, base_dir / nw.file, file=nw.file, input_name=nw.input_name,
                                input_shape=nw.input_shape, output_name=nw.output_name,
                                output_shape=nw.output_shape) for nw in m.networks],
        readme=readme, overwrite=args.overwrite)
    print(f"wrote {path}: accel_filter_s {fit['accel_filter_s']:g} s, fc {np.round(fit['friction'].fc, 3).tolist()} "
          f"N·m, fv {np.round(fit['friction'].fv, 3).tolist()} N·m·s/rad")
    return 0


if __name__ == "__main__":
    sys.exit(main())
