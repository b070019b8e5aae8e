"""`wrench bundle create`: a registry bundle for a user's own robot, self-contained (the description embedded).

Kinds:
- `pfem`: Jacobian-transpose pseudo-inverse on the nominal gravity model of the description, F = pinv(J^T)(-tau_delta)
  at the flange, flange axes (service/estimators/jacobian.py); nothing is fitted.
- `dls`: the same with damped least squares (lambda = `damping`, default 0.05); its contact stage damps the
  near-singular directions (service/bundles/load.py).
- `identified`: the rigid-body + Coulomb + viscous + offset model of service/estimators/identified.py, fitted by
  least squares on the free-motion rows of a recording (qdd by the runtime's backward difference of qd), served as
  a `residual` bundle: tau_ext = tau_model(q, qd, qdd) - tau_measured, F = J^-T tau_ext
  (service/estimators/residual.py).

Free-motion rows: `x_phase == 0` or `x_contact_episode == 0` where the recording has those columns; else the rows
whose recorded force |f| is at most `free_force_n` (N); else (no ground-truth wrench) every row.

The bundle lands at `<registry>/<robot id>/<version>/` (robot id = the description's `id`), written and verified
by `service.bundles.write.write_bundle`, so it serves like a shipped robot's.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from service.errors import WrenchError

if TYPE_CHECKING:
    from service.recordings import Recording
    from service.robots.robot import Robot

KINDS = ("pfem", "dls", "identified")
#: DLS damping when none is given (the shipped dls-1 bundles use the same).
DEFAULT_DLS_DAMPING = 0.05
#: Fewest free-motion samples an identified fit accepts (10 parameters per link plus friction need many poses).
MIN_FIT_SAMPLES = 200


class BundleCreateError(WrenchError):
    """A bundle could not be made from the given robot and data; the message says what to change."""


@dataclass(frozen=True)
class Created:
    """What `create_bundle` wrote: where, for which robot, and a one-line summary of the fit (if any)."""

    path: Path
    robot_id: str
    version: str
    kind: str
    summary: str


def next_version(registry: Path, robot_id: str, kind: str) -> str:
    """`<kind>-<n>` with n one above the highest existing `<kind>-<k>` of this robot (1 when none)."""
    pattern = re.compile(rf"^{re.escape(kind)}-(\d+)$")
    taken = [int(m.group(1)) for p in (registry / robot_id).glob(f"{kind}-*") if (m := pattern.match(p.name))]
    return f"{kind}-{max(taken, default=0) + 1}"


def free_motion_rows(rec: Recording, free_force_n: float = 0.0) -> np.ndarray:
    """Boolean mask [N] of the rows recorded without contact (see the module docstring)."""
    if "x_phase" in rec.extra:
        return np.asarray(rec.extra["x_phase"]) == 0
    if "x_contact_episode" in rec.extra:
        return np.asarray(rec.extra["x_contact_episode"]) == 0
    if rec.wrench is None:
        return np.ones(rec.n_samples, dtype=bool)
    return np.linalg.norm(np.asarray(rec.wrench)[:, :3], axis=1) <= free_force_n


def measured_torque(robot: Robot, rec: Recording) -> np.ndarray:
    """Joint torque [N, n] (N·m, N): tau, or K_T·gear·cur for a motor-current robot."""
    if rec.tau is not None:
        return np.asarray(rec.tau)
    if rec.cur is not None and robot.sensing_mode == "motor_current":
        return np.asarray(rec.cur) * robot.sensing.current_to_torque
    raise BundleCreateError("the recording has no joint torques (tau_*) and no motor currents (cur_*) this robot "
                            "can convert; an identified model is fitted to the measured joint torque")


def fit_identified_model(robot: Robot, rec: Recording, free_force_n: float = 0.0, max_samples: int = 30000,
                         seed: int = 0) -> tuple[Any, int]:
    """The identified model fitted on the free-motion rows of `rec` and the number of rows used."""
    from service.estimators.identified import IdentifiedModel, causal_acceleration

    rows = free_motion_rows(rec, free_force_n)
    qdd = causal_acceleration(rec.qd, rec.t, rec.episode)
    first = np.concatenate([[True], np.diff(rec.episode) != 0])  # no acceleration estimate at a run's start
    idx = np.flatnonzero(rows & ~first)
    if idx.size < MIN_FIT_SAMPLES:
        raise BundleCreateError(f"only {idx.size} free-motion samples in the recording (need {MIN_FIT_SAMPLES}); "
                                "record motion without contact, or raise --free-force to count samples with a "
                                "small measured force as free")
    if idx.size > max_samples:
        idx = np.sort(np.random.default_rng(seed).choice(idx, max_samples, replace=False))
    tau = measured_torque(robot, rec)
    model = IdentifiedModel.fit(robot, rec.q[idx], rec.qd[idx], qdd[idx], tau[idx], rec.gravity[idx],
                                None if rec.load_mass is None else rec.load_mass[idx],
                                None if rec.load_com is None else rec.load_com[idx])
    return model, int(idx.size)


def load_for_robot(path: Path, robot: Robot) -> Recording:
    """The recording at `path`, checked to hold this robot's joints."""
    from service.recordings import load_recording
    from service.robots import same_robot

    rec = load_recording(path, validate_robot=False)
    if rec.dof != robot.dof:
        raise BundleCreateError(f"recording {path} has {rec.dof} joints, robot {robot.id} has {robot.dof}; record "
                                "(or import) the robot's own joints")
    if rec.robot and not same_robot(rec.robot, robot, named_in=path):
        raise BundleCreateError(f"recording {path} is for robot {rec.robot!r}, not this {robot.id!r} (its "
                                "description differs); import the recording with this robot's description")
    return rec


def default_contact(robot: Robot, given: dict[str, Any] | None, damped: bool) -> dict[str, Any] | None:
    """The manifest's default contact: `given` (model, point, offset_m, axes) over the robot's default, or None.

    None leaves the rule of `load._contact_stage` (the robot's default; near-singular directions damped unless
    the bundle is an undamped PFEM). A given spec follows the same rule: `damped` sets damping_m to the
    weak-direction lever arm 1 / DEFAULT_MAX_NOISE_GAIN (m). The spec is built against the robot here, so a link
    that does not exist is refused before anything is written.
    """
    from service.estimators.contact import DEFAULT_MAX_NOISE_GAIN, ContactSolver, ContactSpec

    if not given:
        return None
    damping_m = 1.0 / DEFAULT_MAX_NOISE_GAIN if damped else 0.0
    spec = ContactSpec.parse(given, ContactSpec.default_for(robot))
    ContactSolver(robot, spec, damping_m=damping_m)
    return spec.to_dict() | {"damping_m": damping_m}


def create_bundle(robot_path: str | Path, kind: str, registry: str | Path, *, version: str | None = None,
                  recording: str | Path | None = None, damping: float | None = None, free_force_n: float = 0.0,
                  contact: dict[str, Any] | None = None, overwrite: bool = False,
                  command: str = "wrench bundle create") -> Created:
    """Write a self-contained bundle for the robot described at `robot_path` (URDF + sidecar, or a DH YAML).

    `contact` (model, point, offset_m, axes) sets the bundle's default contact model (`default_contact`).
    """
    from service.bundles.embedded import embedded_sources
    from service.bundles.manifest import sha256_file
    from service.bundles.write import FileSource, provenance, write_bundle
    from service.robots import get_robot

    if kind not in KINDS:
        raise BundleCreateError(f"unknown kind {kind!r}; use one of {', '.join(KINDS)}")
    if kind == "identified" and recording is None:
        raise BundleCreateError("kind identified fits its model to a recording: pass --from REC")
    registry = Path(registry)
    robot = get_robot(robot_path)
    files, robot_names = embedded_sources(robot_path)
    version = version or next_version(registry, robot.id, kind)
    target = registry / robot.id / version
    data: list[str] = []
    rec = None
    if recording is not None:
        rec = load_for_robot(Path(recording), robot)
        data.append(f"{recording} (sha256 {sha256_file(Path(recording))[:16]}, {rec.n_samples} samples)")
    q_range = {"q": [*robot.lower.tolist(), *robot.upper.tolist()]}
    fields: dict[str, Any]
    if kind in ("pfem", "dls"):
        lam = 0.0 if kind == "pfem" else (DEFAULT_DLS_DAMPING if damping is None else float(damping))
        label = "PFEM (Jacobian-transpose pseudo-inverse)" if kind == "pfem" else f"DLS (lambda {lam:g})"
        fields = dict(kind="jacobian", gravity={"kind": "nominal"}, settings={"damping": lam},
                      valid_ranges=q_range, contact=default_contact(robot, contact, damped=lam > 0))
        notes = f"{label} on the nominal gravity model of the robot description"
        summary = label
    else:
        assert rec is not None
        model, n_fit = fit_identified_model(robot, rec, free_force_n)
        dt = float(np.median(np.diff(rec.t))) if rec.n_samples > 1 else 1e-3
        settings = {"model": "identified", "target": "tau", "identified_file": "identified.json", "dt": dt,
                    "damping": 0.0 if damping is None else float(damping)}
        files = [*files, FileSource("identified.json", json.dumps(model.to_dict(), indent=1),
                                    "identified rigid-body + friction parameters")]
        from service.estimators.identified import causal_acceleration

        rows = free_motion_rows(rec, free_force_n)
        qdd = causal_acceleration(rec.qd, rec.t, rec.episode)[rows]
        tau_model = model.predict(rec.q[rows], rec.qd[rows], qdd, rec.gravity[rows])
        rms = np.sqrt(np.mean((tau_model - measured_torque(robot, rec)[rows]) ** 2, axis=0))
        fields = dict(kind="residual", settings=settings, valid_ranges=q_range,
                      contact=default_contact(robot, contact, damped=True),
                      benchmarks={"fit": {"free_motion_samples": n_fit, "torque_rms_residual": [
                          float(f"{v:.4g}") for v in rms], "units": list(robot.torque_units)}})
        notes = (f"identified rigid-body + Coulomb + viscous + offset model, least squares on {n_fit} free-motion "
                 f"samples (|f| <= {free_force_n:g} N where the recording has a wrench)")
        summary = ("identified on " + f"{n_fit} free-motion samples, torque RMS residual "
                   + ", ".join(f"{v:.3g}" for v in rms) + " " + robot.torque_units[0])
    prov = provenance(command, data or ["none: a physics model of the robot description"], 0, notes)
    write_bundle(target, name=f"{robot.id} {kind}", version=version, robot=robot, provenance=prov,
                 files=files, robot_description=robot_names, overwrite=overwrite, **fields)
    return Created(target, robot.id, version, kind, summary)
