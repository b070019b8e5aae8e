"""The model bundle manifest: a strict, versioned description of everything an estimator needs at run time.

A bundle is a directory `models/<robot>/<version>/` holding `manifest.json` and the files it names (ONNX
networks, nothing executable, nothing pickled). Every file is listed with its sha256; loading verifies each.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"

EstimatorKind = Literal["jacobian", "static-dnn", "residual", "sequence", "tool-gravity"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RobotRef(_Strict):
    id: str
    description_sha256: str = Field(description="Robot.fingerprint() of the description trained for")
    joint_names: list[str]
    description_files: list[str] = Field(
        default_factory=list, description="the robot's own description embedded in the bundle (listed under files "
                                          "with their sha256): the description YAML first, then the URDF it names; "
                                          "empty for a shipped robot")


class FeatureSpecModel(_Strict):
    name: str = Field(description="feature builder, e.g. seed000-eq25")
    version: int
    size: int
    names: list[str]
    units: list[str]


class Normaliser(_Strict):
    """x_normalised = (x - mean) / std, per feature (zero-mean unit-variance, seed 000) or min-max to [-1, 1]."""

    kind: Literal["standard", "minmax"] = "standard"
    mean: list[float] = Field(default_factory=list, description="standard: per-feature mean")
    std: list[float] = Field(default_factory=list, description="standard: per-feature std (never 0)")
    low: list[float] = Field(default_factory=list, description="minmax: per-feature minimum")
    high: list[float] = Field(default_factory=list, description="minmax: per-feature maximum")


class OutputScale(_Strict):
    """Network outputs are de-normalised as y = y_net * std + mean (per output)."""

    mean: list[float]
    std: list[float]


class GravitySpec(_Strict):
    kind: Literal["nominal", "point_masses", "regressor"]
    weights_kg: list[float] | None = None
    parameters: list[float] | None = None


class KalmanSpec(_Strict):
    """Per-joint random-walk Kalman filter of seed 001 §4 (velocity-adaptive process noise)."""

    q_min: list[float]
    q_max: list[float]
    beta: list[float]
    gamma: list[float]
    r: list[float]
    p0: list[float]


class NetworkFile(_Strict):
    role: str = Field(description="what the network computes, e.g. wrench, current_joint_3")
    file: str = Field(description="path relative to the bundle directory")
    sha256: str
    input_name: str
    input_shape: list[int | str] = Field(description="ONNX input shape; a string names a dynamic axis")
    output_name: str
    output_shape: list[int | str]


class ExtraFile(_Strict):
    file: str
    sha256: str
    purpose: str = ""


class IntervalsSpec(_Strict):
    kind: Literal["conformal"] = "conformal"
    level: float
    scale: list[float]
    rho_ref: list[float]


class ContactSpecModel(_Strict):
    """The bundle's default contact model (service.estimators.contact); requests and session hellos may override it."""

    model: Literal["wrench", "force", "force_on_link", "joint_torque"] = "wrench"
    point: str = Field("flange", description="flange or tool (wrench, force), or a link name (force_on_link)")
    offset_m: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="contact point in the point frame, m")
    axes: Literal["flange", "tool", "base", "world"] = "flange"
    max_noise_gain: float = Field(50.0, gt=0, description="N per N·m above which a direction counts as near-singular")
    damping_m: float = Field(0.0, ge=0, description="damping (m) of near-singular directions only; 0: none")


class Provenance(_Strict):
    data: list[str] = Field(description="recordings or scenario commands the model was trained on")
    seed: int
    git_commit: str
    command: str
    created: str = Field(description="ISO 8601 UTC")
    notes: str = ""


class Manifest(_Strict):
    schema_version: Literal[1] = SCHEMA_VERSION
    name: str = Field(description="human-readable bundle name")
    version: str
    robot: RobotRef
    kind: EstimatorKind
    output_frame: Literal["flange", "tool", "sensor", "tip"] = "flange"
    contact: ContactSpecModel | None = Field(None, description="default contact model; none: the robot's default "
                                                                "(a wrench with 6 joints or more, else a tool force)")
    features: FeatureSpecModel | None = None
    normaliser: Normaliser | None = None
    output_scale: OutputScale | None = None
    gravity: GravitySpec | None = None
    kalman: KalmanSpec | None = None
    intervals: IntervalsSpec | None = None
    networks: list[NetworkFile] = Field(default_factory=list)
    files: list[ExtraFile] = Field(default_factory=list)
    valid_ranges: dict[str, list[float]] = Field(
        default_factory=dict, description="input channel -> [min per element..., max per element...] seen in training"
    )
    settings: dict[str, Any] = Field(default_factory=dict, description="kind-specific settings (damping, window)")
    provenance: Provenance
    benchmarks: dict[str, Any] = Field(default_factory=dict)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
