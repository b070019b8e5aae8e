"""Wire schemas (pydantic): the OpenAPI documentation of every route and the naive benchmark handler.

The estimate route and the streaming fast path do not validate through these models (orjson + numpy checks in
`service.api.codec` instead, for speed and for the errors' wording); the models document the same fields.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Vector = list[float]
JointValues = list[float] | list[list[float]]


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorBody(BaseModel):
    error: str = Field(description="machine-readable reason, e.g. non_finite_input, joint_count_mismatch")
    detail: str = Field(description="what was wrong and what to check")


class ContactModel(_Wire):
    """Which contact the joint torques are explained by, and the axes of the answer (docs/contact.md)."""

    model: Literal["wrench", "force", "force_on_link", "joint_torque"] | None = Field(
        None, description="wrench (6-D), force (3-D point force), force_on_link, joint_torque")
    point: str | None = Field(None, description="flange or tool (wrench, force), a link name (force_on_link)")
    offset_m: Vector | None = Field(None, description="contact point in the point frame, m")
    axes: Literal["flange", "tool", "base", "world"] | None = Field(None, description="axes of the components")


class Observability(BaseModel):
    rank: int = Field(description="independent combinations of the unknowns the joint torques determine")
    unknowns: int
    noise_gain: list[float | None] = Field(description="per component: error per N·m of torque noise (N per N·m)")
    weakest_direction: Vector = Field(description="answered direction with the largest gain (moments / L)")
    weakest_noise_gain: float | None = Field(None, description="its gain, N per N·m")
    unobservable: dict[str, str] = Field(description="component -> why it has no value")


class EstimateRequest(_Wire):
    """One sample (joint vectors [n]) or a batch ([N, n]); names follow the recording format."""

    q: JointValues | None = Field(None, description="joint positions, rad (m for prismatic joints); required "
                                                      "unless the model reads none (a continuum robot's sequence "
                                                      "model reads only its tendons)")
    qd: JointValues | None = Field(None, description="joint velocities, rad/s")
    qdd: JointValues | None = Field(None, description="joint accelerations, rad/s² (dynamic estimators)")
    tau: JointValues | None = Field(None, description="measured joint torques, N·m (what the actuators exert)")
    cur: JointValues | None = Field(None, description="motor currents, A (motor-current robots: the estimator uses "
                                                           "K_T·gear·cur when tau is absent)")
    g: Vector | list[Vector] | None = Field(None, description="gravity in the base frame, m/s² ([3] or [N, 3]); "
                                                             "default level base (0, 0, -9.80665)")
    load_mass: float | list[float] | None = Field(None, description="declared payload mass, kg (>= 0)")
    load_com: Vector | list[Vector] | None = Field(None, description="payload centre of mass, m, flange frame")
    fap: Vector | list[Vector] | None = Field(None, description="force application point (tool point), m, flange")
    ft: list[float] | list[list[float]] | None = Field(None, description="wrist F/T sensor reading [6] or [N, 6], "
                                                                        "N and N·m, sensor frame (tool-gravity)")
    tendon_pos: list[float] | list[list[float]] | None = Field(
        None, description="tendon displacements [K] or [N, K], m (continuum robots; K = the robot's tendons)")
    tendon_tension: list[float] | list[list[float]] | None = Field(
        None, description="tendon tensions [K] or [N, K], N (continuum robots)")
    t: float | list[float] | None = Field(None, description="sample time, s (stateful estimators)")
    version: str | None = Field(None, description="model version; default: the robot's active version")
    # A plain object here (not ContactModel): this schema is inlined into the OpenAPI request body without $defs.
    contact: str | dict[str, Any] | None = Field(
        None, description="contact model (docs/contact.md): a model name (wrench, force, force_on_link, "
                          "joint_torque) or an object with model, point, offset_m (m), axes (flange, tool, base, "
                          "world); default: the bundle's")


class EstimateResponse(BaseModel):
    """Arrays carry a batch axis only when the request was a batch.

    The contact answer is also under a field named by its quantity and axes (wrench_flange, force_world,
    tau_ext ...): the same values as `wrench` for a wrench model.
    """

    model_config = ConfigDict(extra="allow")

    robot: str
    version: str
    kind: str = Field(description="estimator kind of the bundle (jacobian, static-dnn, ...)")
    frame: str = Field(description="frame of the wrench: its origin and axes (flange, tool, ...)")
    n_samples: int
    axes: list[str] = Field(description="order of the 6 wrench components: f_x..m_z (N, N·m)")
    wrench: list[float | None] | list[list[float | None]] | None = Field(
        None, description="external wrench on the robot, N and N·m (wrench contact models; null where unobservable)")
    contact: ContactModel | None = Field(None, description="the contact model answered")
    components: list[str] | None = Field(None, description="component names of the contact answer, in order")
    observability: Observability | list[Observability] | None = None
    dynamics_ignored_nm: float | list[float] | None = Field(
        None, description="static models on a moving robot: |M qdd + C qd| they treat as contact, N·m")
    out_of_range_channels: list[str] | list[list[str]] | None = Field(
        None, description="input channels outside the model's training envelope")
    sigma: Vector | list[Vector] | None = Field(None, description="half-width of the calibrated 90 % interval per "
                                                                  "axis; null when the bundle has none")
    condition_number: float | None | list[float | None] = Field(
        None, description="sigma_max / sigma_min of J^T; null where a direction is unobservable")
    flags: list[str] | list[list[str]] = Field(
        description="near_singular: s_min / s_max of J^T below 0.05 (condition number above 20: the weakest wrench "
                    "direction's error is amplified 20 times more than the best's; the clients' adapters stop using "
                    "answers above 100, see clients/README.md); out_of_range: an input outside the model's training "
                    "range; warming_up: a windowed / filtered model has not seen enough samples of this session; "
                    "joint_limit: a joint outside its limits; stale_model: the answer's model version is not (or no "
                    "longer) the robot's active one")
    singular_values: Vector | list[Vector] | None = None
    weak_directions: list[Vector] | list[list[Vector]] | None = Field(
        None, description="unit wrench directions (frame axes) the pose barely observes")
    tau_ext: Vector | list[Vector] | None = Field(None, description="external joint torque, N·m")


class RobotEntry(BaseModel):
    id: str
    name: str | None = None
    dof: int | None = None
    joint_names: list[str] = Field(default_factory=list)
    sensing: str | None = None
    version: str | None = Field(None, description="active model version")
    kind: str | None = None
    problem: str | None = Field(None, description="why the active bundle does not load, if it does not")


class RobotList(BaseModel):
    robots: list[RobotEntry]


class VersionEntry(BaseModel):
    version: str
    kind: str | None = None
    created: str | None = None
    active: bool = False
    valid: bool = True
    problem: str | None = None
    name: str | None = None
    sha256: str | None = Field(None, description="sha256 of the bundle's manifest.json")


class VersionList(BaseModel):
    robot: str
    versions: list[VersionEntry]


class RegistryChange(BaseModel):
    robot: str | None = None
    version: str | None = None
    active: str | None = Field(None, description="the robot's active version after the change")
    robots: list[str] | None = None


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Readiness(BaseModel):
    ready: bool
    robots: dict[str, dict[str, Any]]


# --- streaming messages (documentation and the naive handler) ------------------------------------------------------
class Payload(_Wire):
    load_mass: float | None = None
    load_com: Vector | None = None
    fap: Vector | None = None


class Hello(_Wire):
    type: Literal["hello"] = "hello"
    version: str | None = None
    rate_hz: float | None = None
    channels: list[str] | None = None
    payload: Payload | None = None
    fap: Vector | None = None
    g: Vector | None = None
    framing: Literal["json", "msgpack"] = "json"
    drift_time_constant_s: float | None = None
    contact: str | ContactModel | None = None
    derive: bool | list[Literal["qd", "qdd"]] | None = Field(
        None, description="derive qd/qdd causally from q (needs rate_hz; warming_up while the filter settles)")


class Sample(_Wire):
    type: Literal["sample"] = "sample"
    seq: int | None = None
    t: float | None = None
    q: Vector | None = None
    qd: Vector | None = None
    qdd: Vector | None = None
    tau: Vector | None = None
    cur: Vector | None = None
    g: Vector | None = None
    load_mass: float | None = None
    load_com: Vector | None = None
    fap: Vector | None = None
    ft: Vector | None = Field(None, description="F/T sensor reading [6], N and N·m, sensor frame")
    tendon_pos: Vector | None = Field(None, description="tendon displacements [K], m (continuum robots)")
    tendon_tension: Vector | None = Field(None, description="tendon tensions [K], N (continuum robots)")


class Answer(BaseModel):
    type: Literal["answer"] = "answer"
    seq: int | None
    t: float | None
    wrench: Vector
    sigma: Vector | None
    flags: list[str]
    condition_number: float | None
    version: str
    tared: bool
    drift_tracking: bool
    dropped: int
    latency_us: float
