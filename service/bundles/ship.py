"""Write the shipped bundles: `python -m service.bundles.ship [--out models] [--n-cal 10000] [--n-test 10000]`.

For every shipped robot (`service.robots.list_robot_ids()`):
- `<robot>/pfem-1/`: the Jacobian-transpose pseudo-inverse (PFEM, damping 0) on the nominal gravity model;
- `<robot>/dls-1/`: the damped least-squares variant, damping 0.05;
both with split-conformal 90 % intervals calibrated on a held-out simulated static set (scenario random-wrench),
and the coverage on a second, independent held-out set recorded under `benchmarks`. A new robot's
`<robot>/ACTIVE` pins pfem-1; an existing pin (a learned bundle shipped for that robot) is kept. Everything is
seeded, so a rerun gives the same numbers; a bundle whose manifest would differ only in its creation time and git
commit is left as it is.

Effects of the twin for calibration: the robot's `@realistic` preset when `service.sim.effects.presets.REALISTIC`
has one; otherwise the sensor-stage effects that exist (seeded random draws of `sensor_gain`, plus `noise` and
`quantisation` where registered), which the provenance notes say.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from service.bundles.load import read_manifest
from service.bundles.registry import ACTIVE, EMBEDDED_ROOT
from service.bundles.write import git_commit, manifest_json, provenance, utc_now, write_bundle

VARIANTS = (("pfem-1", 0.0, "PFEM (Jacobian-transpose pseudo-inverse)"),
            ("dls-1", 0.05, "DLS (damped least squares, lambda 0.05)"))
LEVEL = 0.9
CAL_SEED = 5001
TEST_SEED = 6001
EFFECT_SEED = 77
#: Sensor-stage effects used when a robot has no @realistic preset (only those registered are used).
FALLBACK_EFFECTS = ("sensor_gain", "noise", "quantisation")


def calibration_effects(robot: Any) -> tuple[list[Any], str, str]:
    """(effects, spec, note) for the calibration sets of `robot`."""
    from service.sim.effects import EFFECTS, effects_to_spec, parse_effects
    from service.sim.effects.presets import REALISTIC, application_order

    if robot.id in REALISTIC:
        effects = parse_effects("@realistic", robot)
        return effects, "@realistic", f"effects: the @realistic preset of {robot.id} ({effects_to_spec(effects)})"
    rng = np.random.default_rng(EFFECT_SEED)
    effects = []
    for name in FALLBACK_EFFECTS:
        cls = EFFECTS.get(name)
        if cls is None or (cls.sensing is not None and robot.sensing_mode not in cls.sensing):
            continue
        effects.append(cls.random(robot, rng))
    effects = application_order(effects)
    spec = effects_to_spec(effects)
    used = [e.name for e in effects]
    missing = [n for n in FALLBACK_EFFECTS if n not in used]
    note = (f"effects: no @realistic preset for {robot.id} when this bundle was generated; calibrated with "
            f"sensor-stage effects only ({spec or 'none: the ideal twin'}; not available: "
            f"{', '.join(missing) or 'none'}); friction and model errors are not in these intervals")
    return effects, spec, note


def _tau(robot: Any, rec: Any) -> np.ndarray:
    """Measured joint torque: the recording's tau, or K_T·gear·cur for a current-sensing robot."""
    if rec.tau is not None:
        return np.asarray(rec.tau)
    return np.asarray(rec.cur) * robot.sensing.current_to_torque


def errors_and_rho(robot: Any, rec: Any, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """Estimation errors [N, 6] of PFEM/DLS on a recording and the pinv row norms [N, 6] at its poses."""
    from service.estimators.base import FLAG_NEAR_SINGULAR, JointInputs
    from service.estimators.gravity import NominalGravity
    from service.estimators.jacobian import JacobianEstimator, observability
    from service.estimators.uncertainty import pinv_row_norms

    est = JacobianEstimator(robot, NominalGravity(robot), damping)
    inputs = JointInputs.build(robot, rec.q, tau=_tau(robot, rec), gravity=rec.gravity, load_mass=rec.load_mass,
                               load_com=rec.load_com)
    out = est.estimate(inputs)
    _, s, _ = observability(est.physics.jacobian(inputs.q, "flange", "local"))
    assert out.weak_directions is not None
    rho = pinv_row_norms(out.weak_directions, s, np.where(out.flags & FLAG_NEAR_SINGULAR, damping, 0.0))
    return out.wrench - np.asarray(rec.wrench), rho


def _r(values: Any, digits: int = 6) -> list[float]:
    return [float(f"{float(v):.{digits}g}") for v in np.atleast_1d(values)]


def build_robot_bundles(robot_id: str, out: Path, n_cal: int, n_test: int, command: str) -> list[str]:
    from service.estimators.uncertainty import ConformalIntervals
    from service.robots import get_robot
    from service.sim.scenarios import get_scenarios, no_progress

    robot = get_robot(robot_id)
    scenario = get_scenarios()["random-wrench"]
    effects, spec, note = calibration_effects(robot)
    cal = scenario.generate(robot, n_cal, CAL_SEED, effects, no_progress)
    test = scenario.generate(robot, n_test, TEST_SEED, effects, no_progress)
    data = [f"wrench sim random-wrench --robot {robot_id} --n {n_cal} --seed {CAL_SEED} --effects '{spec}' "
            "(calibration)",
            f"wrench sim random-wrench --robot {robot_id} --n {n_test} --seed {TEST_SEED} --effects '{spec}' "
            "(coverage test)"]
    lines = []
    for version, damping, label in VARIANTS:
        err_cal, rho_cal = errors_and_rho(robot, cal, damping)
        intervals = ConformalIntervals.calibrate(err_cal, rho_cal, LEVEL)
        intervals = ConformalIntervals(LEVEL, tuple(_r(intervals.scale)), tuple(_r(intervals.rho_ref)))
        err_test, rho_test = errors_and_rho(robot, test, damping)
        coverage = intervals.coverage(err_test, rho_test)
        abs_err = np.abs(err_test)
        benchmarks = {
            "coverage_test": {
                "set": data[1], "level": LEVEL, "coverage": _r(coverage, 4),
                "median_half_width": _r(np.median(intervals.half_width(rho_test), axis=0), 4),
                "median_abs_error": _r(np.median(abs_err, axis=0), 4),
                "rmse": _r(np.sqrt(np.mean(err_test**2, axis=0)), 4),
                "units": ["N", "N", "N", "N·m", "N·m", "N·m"],
            }
        }
        notes = (f"{label} on the nominal gravity model; split-conformal {LEVEL:.0%} intervals calibrated on "
                 f"{n_cal} held-out static samples; {note}; torques of current-sensing robots are K_T·gear·I")
        prov_args = dict(command=command, data=data, seed=CAL_SEED, notes=notes)
        target = out / robot_id / version
        fields = dict(name=f"{robot_id} {label}", version=version, robot=robot, kind="jacobian",
                      gravity={"kind": "nominal"}, intervals=intervals,
                      valid_ranges={"q": list(robot.lower) + list(robot.upper)},
                      settings={"damping": damping}, benchmarks=benchmarks)
        if _unchanged(target, fields, prov_args):
            lines.append(f"{robot_id}/{version}: unchanged")
            continue
        write_bundle(target, provenance=provenance(**prov_args), overwrite=True, **fields)  # type: ignore[arg-type]
        lines.append(f"{robot_id}/{version}: coverage {' '.join(f'{c:.3f}' for c in coverage)}")
    active = out / robot_id / ACTIVE
    if not active.exists():  # a robot's learned bundle, once shipped and activated, stays its default
        active.write_text("pfem-1\n", encoding="utf-8")
    return lines


def _unchanged(target: Path, fields: dict[str, Any], prov_args: dict[str, Any]) -> bool:
    """Whether the existing bundle equals what would be written, up to its creation time and git commit."""
    if not (target / "manifest.json").is_file():
        return False
    try:
        existing, _ = read_manifest(target)
    except Exception:  # an unreadable old bundle is simply rewritten
        return False
    import shutil
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / target.name
        prov = provenance(**prov_args, created=existing.provenance.created, commit=existing.provenance.git_commit)
        write_bundle(probe, provenance=prov, verify=False, **fields)  # type: ignore[arg-type]
        new, _ = read_manifest(probe)
        shutil.rmtree(probe)
    return manifest_json(new) == manifest_json(existing)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m service.bundles.ship", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=EMBEDDED_ROOT, help="registry root to write (default: models/)")
    parser.add_argument("--n-cal", type=int, default=10_000, help="calibration samples per robot")
    parser.add_argument("--n-test", type=int, default=10_000, help="coverage-test samples per robot")
    parser.add_argument("--robot", action="append", help="only these robots (repeatable)")
    args = parser.parse_args(argv)
    from service.robots import list_robot_ids

    command = shlex.join(["python", "-m", "service.bundles.ship", *(sys.argv[1:] if argv is None else argv)])
    robots = args.robot or list_robot_ids()
    print(f"writing bundles for {', '.join(robots)} into {args.out} (git {git_commit()}, {utc_now()})")
    summary: dict[str, list[str]] = {}
    for rid in robots:
        summary[rid] = build_robot_bundles(rid, args.out, args.n_cal, args.n_test, command)
        for line in summary[rid]:
            print("  " + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
