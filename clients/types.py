"""Typed results of the client library: frozen dataclasses, built from the service's answers.

Units: N and N·m; seconds. `Wrench` is the external wrench the environment exerts on the robot, at the origin of
`frame` in its axes (the service's convention; `flange` for the Jacobian and learned estimators, `tip` for the
continuum's sequence estimators).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")


@dataclass(frozen=True)
class Wrench:
    """Force (N) and moment (N·m), six numbers in the order f_x, f_y, f_z, m_x, m_y, m_z."""

    fx: float
    fy: float
    fz: float
    mx: float
    my: float
    mz: float

    @staticmethod
    def of(values: Sequence[float] | np.ndarray) -> Wrench:
        v = [float(x) for x in values]
        if len(v) != 6:
            raise ValueError(f"a wrench has 6 components (f_x..m_z), got {len(v)}")
        return Wrench(*v)

    @staticmethod
    def nan() -> Wrench:
        return Wrench(*([math.nan] * 6))

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.fx, self.fy, self.fz, self.mx, self.my, self.mz)

    def as_array(self) -> np.ndarray:
        return np.array(self.as_tuple())

    @property
    def force(self) -> tuple[float, float, float]:
        return (self.fx, self.fy, self.fz)

    @property
    def moment(self) -> tuple[float, float, float]:
        return (self.mx, self.my, self.mz)

    @property
    def force_norm(self) -> float:
        return math.sqrt(self.fx * self.fx + self.fy * self.fy + self.fz * self.fz)

    @property
    def moment_norm(self) -> float:
        return math.sqrt(self.mx * self.mx + self.my * self.my + self.mz * self.mz)

    @property
    def finite(self) -> bool:
        return all(math.isfinite(x) for x in self.as_tuple())


@dataclass(frozen=True)
class Estimate:
    """One answer: the wrench with its frame, flags, model version and latency.

    latency_s: client-measured round trip (request sent -> answer decoded); server_latency_s: the service's own
    receive -> answer time where it states it (streaming `latency_us`). seq / t echo the sample's; tared,
    drift_tracking and dropped are the streaming session's state (HTTP answers: False, False, 0).
    """

    wrench: Wrench
    frame: str
    flags: frozenset[str]
    version: str
    latency_s: float
    robot: str = ""
    kind: str | None = None
    sigma: Wrench | None = None
    condition_number: float | None = None
    seq: int | None = None
    t: float | None = None
    server_latency_s: float | None = None
    tared: bool = False
    drift_tracking: bool = False
    dropped: int = 0
    session_id: int | None = None
    #: samples the service skipped since the previous answer (a session with a deadline that fell behind)
    skipped: int = 0
    #: the service's age of this answer: sample read -> answer handed to the transport (deadline sessions)
    age_s: float | None = None

    @property
    def stale_model(self) -> bool:
        """The answer comes from a version that is no longer the robot's active one (a pinned session)."""
        return "stale_model" in self.flags


@dataclass(frozen=True)
class BatchEstimate:
    """A batch answer: arrays with one row per sample."""

    wrench: np.ndarray  # [N, 6]
    frame: str
    flags: tuple[frozenset[str], ...]
    version: str
    latency_s: float
    robot: str = ""
    kind: str | None = None
    sigma: np.ndarray | None = None  # [N, 6]
    condition_number: np.ndarray | None = None  # [N], nan where unobservable

    @property
    def n_samples(self) -> int:
        return int(self.wrench.shape[0])

    def __getitem__(self, i: int) -> Estimate:
        return Estimate(wrench=Wrench.of(self.wrench[i]), frame=self.frame, flags=self.flags[i],
                        version=self.version, latency_s=self.latency_s, robot=self.robot, kind=self.kind,
                        sigma=None if self.sigma is None else Wrench.of(self.sigma[i]),
                        condition_number=None if self.condition_number is None else float(self.condition_number[i]))


@dataclass(frozen=True)
class Rejected:
    """The service refused one sample (an error frame); the session stays open."""

    seq: int | None
    error: str
    detail: str
    latency_s: float = math.nan


@dataclass(frozen=True)
class SessionInfo:
    """The service's answer to a hello: the pinned model version and the session's settings."""

    session_id: int
    robot: str
    version: str
    kind: str
    frame: str
    dof: int
    joint_names: tuple[str, ...]
    channels: tuple[str, ...]
    rate_hz: float | None
    framing: str
    stateful: bool
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @staticmethod
    def of(msg: Mapping[str, Any]) -> SessionInfo:
        return SessionInfo(session_id=int(msg.get("session_id", 0)), robot=str(msg.get("robot", "")),
                           version=str(msg.get("version", "")), kind=str(msg.get("kind", "")),
                           frame=str(msg.get("frame", "")), dof=int(msg.get("dof", 0)),
                           joint_names=tuple(msg.get("joint_names") or ()), channels=tuple(msg.get("channels") or ()),
                           rate_hz=msg.get("rate_hz"), framing=str(msg.get("framing", "json")),
                           stateful=bool(msg.get("stateful", False)), raw=dict(msg))


@dataclass(frozen=True)
class Gap:
    """Samples a streaming session lost while it was down, and how it came back.

    first_seq..last_seq: the sequence numbers sent (or due) that never got an answer (None when none was sent);
    n_samples: how many; duration_s: from the loss being noticed to the new session's first answer (monotonic
    clock); reason: why the old session ended; old/new session ids and versions; tare_restored: a tare of the
    old session was carried over (the client subtracts its offset); notes: what else the resume could not keep
    (a stateful estimator restarts warming up, drift tracking restarts its reference, a pinned version gone).
    """

    first_seq: int | None
    last_seq: int | None
    n_samples: int
    started: float
    duration_s: float
    reason: str
    old_session: int | None
    new_session: int | None
    old_version: str | None
    new_version: str | None
    reconnect_attempts: int
    tare_restored: bool = False
    notes: tuple[str, ...] = ()

    @property
    def version_changed(self) -> bool:
        return self.old_version != self.new_version


def estimate_from_answer(msg: Mapping[str, Any], latency_s: float, *, frame: str = "", robot: str = "",
                         kind: str | None = None, session_id: int | None = None,
                         offset: Sequence[float] | None = None) -> Estimate:
    """An `Estimate` from a streaming answer frame (offset: a client-side tare carried over a resume)."""
    w = msg["wrench"]
    if offset is not None:
        w = [a - b for a, b in zip(w, offset, strict=True)]
    sigma = msg.get("sigma")
    lat = msg.get("latency_us")
    cond = msg.get("condition_number")
    return Estimate(wrench=Wrench(*w), frame=frame, flags=frozenset(msg.get("flags") or ()),
                    version=str(msg.get("version", "")), latency_s=latency_s, robot=robot, kind=kind,
                    sigma=None if sigma is None else Wrench(*sigma),
                    condition_number=None if cond is None else float(cond), seq=msg.get("seq"), t=msg.get("t"),
                    server_latency_s=None if lat is None else float(lat) * 1e-6,
                    tared=bool(msg.get("tared", False)) or offset is not None,
                    drift_tracking=bool(msg.get("drift_tracking", False)), dropped=int(msg.get("dropped", 0)),
                    session_id=session_id, skipped=int(msg.get("skipped", 0)),
                    age_s=None if msg.get("age_us") is None else float(msg["age_us"]) * 1e-6)


def _nan_none(values: Any) -> np.ndarray:
    return np.array([math.nan if v is None else v for v in values], dtype=float)


def estimate_from_http(body: Mapping[str, Any], latency_s: float) -> Estimate | BatchEstimate:
    """An `Estimate` (one sample) or `BatchEstimate` (a batch) from `POST /v1/robots/{robot}/wrench`'s body."""
    wrench = body["wrench"]
    common: dict[str, Any] = {"frame": str(body.get("frame", "")), "version": str(body.get("version", "")),
              "latency_s": latency_s, "robot": str(body.get("robot", "")), "kind": body.get("kind")}
    sigma = body.get("sigma")
    cond = body.get("condition_number")
    if wrench and isinstance(wrench[0], list):  # a batch
        return BatchEstimate(wrench=np.asarray(wrench, dtype=float),
                             flags=tuple(frozenset(f) for f in body.get("flags") or [[] for _ in wrench]),
                             sigma=None if sigma is None else np.asarray(sigma, dtype=float),
                             condition_number=None if cond is None else _nan_none(cond), **common)
    return Estimate(wrench=Wrench(*wrench), flags=frozenset(body.get("flags") or ()),
                    sigma=None if sigma is None else Wrench(*sigma),
                    condition_number=None if cond is None else float(cond), **common)
