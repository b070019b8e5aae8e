"""Run a bundle over a recording: the estimate per sample, in the contact model's components and axes.

    from service.offline.run import load_model, run_offline
    bundle = load_model("teststand/pfem-1", registry="models")     # or a bundle directory
    out = run_offline(bundle, recording, contact=None)              # the bundle's default contact model
    out.table()                                                     # pyarrow table: t, episode, f_x_base, ...

Columns (one row per sample of the recording): `t`, `episode`; the answer's components named with their axes
(`f_x_flange` .. `m_z_flange` for a wrench, `f_x_base` .. for a force in base axes, `tau_ext_1` .. for the joint
torque); `sigma_<component>` where the model is calibrated; `flags` (bit mask) and one boolean column per flag
(`near_singular`, ...); `observable_<component>` (whether the joints determine that component at this pose: where
they do not the value is NaN) and `noise_gain_<component>` (error per unit joint-torque noise, N per N·m); `rank`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from service.errors import WrenchError

if TYPE_CHECKING:
    import pyarrow as pa

    from service.bundles.load import LoadedBundle
    from service.estimators.base import JointInputs, WrenchEstimate
    from service.estimators.contact import ContactAnswer, ContactSpec
    from service.recordings import Recording

#: Parquet schema metadata key of an estimate file.
METADATA_KEY = b"wrench_estimate"


class OfflineError(WrenchError):
    """An offline estimate or evaluation cannot run on this model and recording; the message says why."""


def load_model(model: str, registry: str | Path | None = None) -> LoadedBundle:
    """The bundle named by `model`: a bundle directory (holding manifest.json) or ROBOT[/VERSION] in the registry.

    The registry is `registry`, else $WRENCH_REGISTRY, else the shipped models/.
    """
    from service.bundles.load import load_bundle
    from service.bundles.registry import Registry, registry_root

    path = Path(model)
    if (path / "manifest.json").is_file():
        return load_bundle(path)
    robot, _, version = model.partition("/")
    if not robot or "/" in version:
        raise OfflineError(f"--model {model!r}: give ROBOT/VERSION (e.g. teststand/pfem-1), ROBOT for its active "
                           "version, or a bundle directory")
    return Registry(registry_root(registry)).get(robot, version or None)


def _derive_missing(rec: Recording) -> Recording:
    """The recording with qd/qdd derived from q where it has no column for them (`recordings.derive_missing`).

    The loader's own qd (a plain gradient) is derived again the same way, so one derivation describes both.
    """
    if rec.qdd is not None and "qd" not in rec.derived:
        return rec
    try:
        from service.recordings import derive_missing
    except ImportError:  # an installation without the derivation: estimators see what was recorded
        return rec
    return derive_missing(rec)


def recording_for(bundle: LoadedBundle, path: str | Path) -> Recording:
    """The recording at `path`, checked to hold the bundle's robot's joints (qd/qdd derived where missing)."""
    from service.recordings import load_recording

    rec = load_recording(path, validate_robot=False)
    robot = bundle.robot
    if rec.dof != robot.dof:
        raise OfflineError(f"recording {path} has {rec.dof} joints, model {bundle.robot_id}/{bundle.version} is for "
                           f"{robot.dof}; use the recording of this robot")
    from service.robots import same_robot

    if rec.robot and not same_robot(rec.robot, robot, named_in=path):
        raise OfflineError(f"recording {path} is for robot {rec.robot!r}, the model {bundle.robot_id}/"
                           f"{bundle.version} for another description of {bundle.robot_id!r}; use the model made "
                           "for this robot")
    return _derive_missing(rec)


def contact_spec(bundle: LoadedBundle, model: str | None = None, point: str | None = None,
                 axes: str | None = None, offset_m: tuple[float, float, float] | None = None) -> ContactSpec | None:
    """The contact spec of the options over the bundle's default (None: the model has no contact stage)."""
    from service.estimators.contact import ContactSpec

    stage = bundle.contact
    given = {k: v for k, v in (("model", model), ("point", point), ("axes", axes),
                               ("offset_m", None if offset_m is None else list(offset_m))) if v is not None}
    if stage is None:
        if given:
            raise OfflineError(f"the {bundle.kind} model of {bundle.robot_id} answers in its own frame only; leave "
                               "--contact, --point and --axes out")
        return None
    return ContactSpec.parse(given or None, stage.default)


def episode_runs(episode: np.ndarray) -> list[slice]:
    """Contiguous runs of one episode value, in order."""
    n = episode.shape[0]
    cuts = np.flatnonzero(np.diff(episode) != 0) + 1
    bounds = [0, *cuts.tolist(), n]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def estimate_recording(bundle: LoadedBundle, inputs: JointInputs, episode: np.ndarray) -> WrenchEstimate:
    """`estimator.estimate` over the inputs; a stateful estimator runs a fresh session per episode (in order)."""
    from service.estimators.base import WrenchEstimate

    if not bundle.estimator.stateful:
        return bundle.estimate(inputs)
    return WrenchEstimate.concat([bundle.estimate(inputs.slice(sl)) for sl in episode_runs(episode)])


def _column_names(answer: ContactAnswer) -> list[str]:
    spec = answer.spec
    if spec.model == "joint_torque":
        return [f"tau_ext_{k + 1}" for k in range(len(answer.components))]
    return [f"{c}_{spec.axes}" for c in answer.components]


@dataclass(frozen=True)
class OfflineEstimate:
    """The estimate of a recording: the raw `WrenchEstimate`, its contact answer (or None) and the columns."""

    bundle: LoadedBundle
    estimate: WrenchEstimate
    contact: ContactAnswer | None
    t: np.ndarray
    episode: np.ndarray
    names: list[str]
    values: np.ndarray  # [N, m] in `names` order, NaN where unobservable
    observable: np.ndarray  # [N, m] bool
    flags: np.ndarray  # [N] int64
    sigma: np.ndarray | None = None
    noise_gain: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def components(self) -> list[str]:
        if self.contact is not None:
            return list(self.contact.components)
        from service.estimators.base import WRENCH_AXES

        return list(WRENCH_AXES)

    def table(self) -> pa.Table:
        import pyarrow as pa

        from service.estimators.base import FLAG_NAMES

        cols: dict[str, Any] = {"t": self.t, "episode": self.episode}
        for j, name in enumerate(self.names):
            cols[name] = self.values[:, j]
        if self.sigma is not None:
            for j, name in enumerate(self.names):
                cols[f"sigma_{name}"] = self.sigma[:, j]
        cols["flags"] = self.flags
        for bit, flag in FLAG_NAMES.items():
            cols[flag] = (self.flags & bit) != 0
        for j, name in enumerate(self.names):
            cols[f"observable_{name}"] = self.observable[:, j]
        if self.noise_gain is not None:
            for j, name in enumerate(self.names):
                cols[f"noise_gain_{name}"] = self.noise_gain[:, j]
        if self.contact is not None:
            cols["rank"] = np.asarray(self.contact.rank, dtype=np.int64)
        table = pa.table({k: pa.array(np.asarray(v)) for k, v in cols.items()})
        return table.replace_schema_metadata({METADATA_KEY: json.dumps(self.meta, sort_keys=True).encode()})


def run_offline(bundle: LoadedBundle, rec: Recording, contact: ContactSpec | None = None,
                source: str = "") -> OfflineEstimate:
    """The bundle's estimate of every sample of `rec`, in the contact model `contact` (default: the bundle's)."""
    from service.estimators.base import FLAG_NEAR_SINGULAR, JointInputs
    from service.estimators.jacobian import WEAK_DIRECTION_RATIO

    inputs = JointInputs.from_recording(rec, bundle.robot)
    est = estimate_recording(bundle, inputs, np.asarray(rec.episode))
    stage = bundle.contact
    meta: dict[str, Any] = {"robot": bundle.robot_id, "version": bundle.version, "kind": bundle.kind,
                            "manifest_sha256": bundle.sha256, "recording": source, "n_samples": est.n_samples,
                            "derived": sorted(rec.derived)}
    derivation = getattr(rec, "derivation", None)
    if derivation:
        meta["derivation"] = dict(derivation)
    if stage is not None:
        spec = contact or stage.default
        answer = stage.answer(est, inputs.q, spec)
        flags = (est.flags & ~FLAG_NEAR_SINGULAR) | np.where(answer.near_singular, FLAG_NEAR_SINGULAR, 0)
        meta |= {"contact": spec.to_dict(), "components": list(answer.components), "frame": spec.axes}
        return OfflineEstimate(bundle, est, answer, np.asarray(rec.t), np.asarray(rec.episode),
                               _column_names(answer), np.asarray(answer.values, dtype=float),
                               np.asarray(answer.observable, dtype=bool), flags.astype(np.int64), answer.sigma,
                               np.asarray(answer.noise_gain, dtype=float), meta)
    # No contact stage (a model answering in its own frame): the 6-D wrench, an axis observable where it lies in
    # the span of the directions the joints see (singular value above WEAK_DIRECTION_RATIO of the largest).
    from service.estimators.base import WRENCH_AXES

    observable = np.ones(est.wrench.shape, dtype=bool)
    if est.singular_values is not None and est.weak_directions is not None:
        s, U = est.singular_values, est.weak_directions
        seen = s > WEAK_DIRECTION_RATIO * np.maximum(s[:, :1], 1e-300)
        leak = np.einsum("naj,nj->na", U**2, (~seen).astype(float))
        observable = leak < 1e-9
    values = np.where(observable, est.wrench, np.nan)
    meta |= {"components": list(WRENCH_AXES), "frame": est.frame}
    return OfflineEstimate(bundle, est, None, np.asarray(rec.t), np.asarray(rec.episode),
                           [f"{a}_{est.frame}" for a in WRENCH_AXES], values, observable, est.flags.astype(np.int64),
                           est.sigma, None, meta)


def write_estimate(out: OfflineEstimate, path: str | Path) -> Path:
    """Write the estimate table as Parquet (.parquet) or CSV (.csv); its path."""
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = out.table()
    if path.suffix.lower() == ".csv":
        pa_csv.write_csv(table, path)
    else:
        pq.write_table(table, path)
    return path
