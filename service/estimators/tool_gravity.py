"""Tool gravity identification and F/T sensor calibration (seed 003): the `tool-gravity` estimator kind.

A wrist F/T sensor reads the tool's weight (plus the sensor's offsets and whatever else hangs on it, such as its
cable) and the interaction. This module holds the runtime side, numpy/Pinocchio/onnxruntime only, never torch:

- orientation representations (`orientation_features`): the gravity direction in the mount frame (3), the 6-D
  representation of Zhou et al. 2019 (the first two columns of the rotation matrix, continuous over SO(3)), and
  the raw Z-Y-X Euler angles seed 003 feeds its networks (with their ±pi wrap-around jumps, kept for comparison);
- the general physical model (`ToolParameters`, fitted by `fit_physical`): mass m, centre of mass c, six sensor
  offsets and the rotation Q of the sensor's reading frame in the mount (flange) frame:
  f = m Q^T R^T g + f_0, m = c x f_grav + t_0;
- seed 003's curve-fitting model, eq. 4 (`CurveFit`, `fit_curve`): mass, three force offsets a, b, c and the
  mounting deviation d about the sensor z axis, as a function of the tool-direction angles theta_1, theta_2;
- the SVD (Kabsch) calibration of seed 003 §3.2 (`kabsch`, `fit_calibration`), reflections corrected, degenerate
  data refused (`DegenerateCalibration`), and F_h = R (F_S - F_gravity) + t (eq. 12; `Calibration.apply`);
- `ToolGravityEstimator`: raw sensor wrench ft [N, 6] and the flange pose (from q) in, the interaction wrench at
  the flange origin in flange axes out, with the tool gravity from an ONNX network or the physical model.

Frames. `R` is the mount frame's orientation in the base frame (the flange, from forward kinematics; for data that
records a sensor link's pose, that link). `g` is gravity in base coordinates (m/s², default level base). The
sensor reports in its *reading frame*; its orientation in the mount frame (`Q` of the physical model, `rotation`
of the calibration) holds the nominal mounting and any mounting deviation (seed 003's d about z, and tilts).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from service.errors import WrenchError
from service.estimators.base import FLAG_OUT_OF_RANGE, Estimator, JointInputs, WrenchEstimate
from service.estimators.envelope import InputEnvelope
from service.physics.core import STANDARD_GRAVITY, Physics
from service.robots.robot import Robot

Representation = Literal["gravity", "6d", "euler"]
REPRESENTATIONS: dict[str, int] = {"gravity": 3, "6d": 6, "euler": 3}
#: seed 003 eq. 4 and 13 use g = 9.8 m/s².
SEED003_G = 9.8
WRENCH_AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")


class ToolGravityError(WrenchError):
    """A tool-gravity fit, calibration or bundle that cannot work as asked."""


class DegenerateCalibration(ToolGravityError):
    """The calibration pairs do not determine a rotation (too few, or all along one line)."""

    def __init__(self, problem: str):
        super().__init__(f"SVD calibration: {problem}")


# --- orientation representations ---------------------------------------------------------------------------------

def feature_names(representation: str) -> list[str]:
    if representation == "gravity":
        return ["g_hat_x", "g_hat_y", "g_hat_z"]
    if representation == "6d":
        return ["base_x_x", "base_x_y", "base_x_z", "base_z_x", "base_z_y", "base_z_z"]
    if representation == "euler":
        return ["euler_x", "euler_y", "euler_z"]
    raise ToolGravityError(f"unknown orientation representation {representation!r}; known: "
                           f"{', '.join(REPRESENTATIONS)}")


def euler_zyx(R: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles [N, 3] = (theta_x roll, theta_y pitch, theta_z yaw), rad, R = Rz Ry Rx (wraps at ±pi)."""
    R = np.asarray(R, dtype=float)
    roll = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    pitch = -np.arcsin(np.clip(R[:, 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.stack([roll, pitch, yaw], axis=1)


def orientation_features(R: np.ndarray, gravity_base: np.ndarray | None = None,
                         representation: str = "6d") -> np.ndarray:
    """Network inputs [N, k] for mount orientations R [N, 3, 3] (base frame).

    gravity: unit gravity direction in the mount frame, R^T g / |g| (what gravity alone depends on; follows a
    tilted base through `gravity_base`); 6d: the base x and z axes in the mount frame, R^T e_x and R^T e_z, i.e.
    the first and third columns of R^T (the 6-D representation of Zhou et al. 2019 of the base-in-mount rotation:
    continuous, the full orientation, and on a level base its second half is minus the gravity direction, so
    that gravity enters linearly); euler: Z-Y-X Euler angles of R (seed 003's input; jumps by 2 pi at the
    wrap-around).
    """
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    if representation == "gravity":
        g = np.broadcast_to(STANDARD_GRAVITY if gravity_base is None else np.asarray(gravity_base, dtype=float),
                            (R.shape[0], 3))
        gm = np.einsum("nji,nj->ni", R, g)
        return gm / np.linalg.norm(gm, axis=1, keepdims=True)
    if representation == "6d":
        return np.concatenate([R[:, 0, :], R[:, 2, :]], axis=1)
    if representation == "euler":
        return euler_zyx(R)
    feature_names(representation)  # raises with the list of known names
    raise AssertionError


def gravity_in_mount(R: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
    """Gravity vector [N, 3] (m/s²) in the mount frame: R^T g."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    g = np.broadcast_to(STANDARD_GRAVITY if gravity_base is None else np.asarray(gravity_base, dtype=float),
                        (R.shape[0], 3))
    return np.einsum("nji,nj->ni", R, g)


# --- rotations -----------------------------------------------------------------------------------------------------

def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix of a rotation vector (axis x angle, rad)."""
    v = np.asarray(v, dtype=float)
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        K = _skew(v)
        return np.eye(3) + K
    k = v / theta
    K = _skew(k)
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (degrees) of the rotation R_a R_b^T: how far apart two orientations are."""
    M = np.asarray(R_a) @ np.asarray(R_b).T
    return float(np.degrees(np.arccos(np.clip((np.trace(M) - 1.0) / 2.0, -1.0, 1.0))))


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _skew_batch(v: np.ndarray) -> np.ndarray:
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def nearest_rotation(A: np.ndarray) -> np.ndarray:
    """The rotation closest to A in the Frobenius norm (polar decomposition; det forced to +1)."""
    U, _s, Vt = np.linalg.svd(A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


# --- the general physical model -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class ToolParameters:
    """The tool on the sensor: f = m Q^T g_mount + f_0, m = c x (m Q^T g_mount) + t_0 (reading frame, SI units).

    mass (kg); com (m, reading frame); force_offset (N) and torque_offset (N·m) of the sensor; rotation Q [3, 3]:
    the reading frame's axes in the mount frame (sensor-to-flange rotation), so g_reading = Q^T g_mount.
    """

    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    force_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[tuple[float, ...], ...] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

    @property
    def Q(self) -> np.ndarray:
        return np.asarray(self.rotation, dtype=float)

    def predict_from_gravity(self, g_mount: np.ndarray) -> np.ndarray:
        """Sensor reading [N, 6] with no interaction, for gravity g_mount [N, 3] (m/s², mount frame)."""
        g_r = np.asarray(g_mount, dtype=float).reshape(-1, 3) @ self.Q  # rows: Q^T g
        f = self.mass * g_r
        m = np.cross(np.asarray(self.com), f)
        return np.concatenate([f + np.asarray(self.force_offset), m + np.asarray(self.torque_offset)], axis=1)

    def predict(self, R: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
        """Sensor reading [N, 6] with no interaction for mount orientations R [N, 3, 3] (base frame)."""
        return self.predict_from_gravity(gravity_in_mount(R, gravity_base))

    def to_dict(self) -> dict[str, Any]:
        return {"mass": float(self.mass), "com": [float(x) for x in self.com],
                "force_offset": [float(x) for x in self.force_offset],
                "torque_offset": [float(x) for x in self.torque_offset],
                "rotation": [float(x) for x in self.Q.reshape(-1)]}

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> ToolParameters:
        rot = np.asarray(d.get("rotation", np.eye(3).reshape(-1)), dtype=float).reshape(3, 3)
        if abs(np.linalg.det(rot) - 1.0) > 1e-6 or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
            raise ToolGravityError("physical model: rotation is not a rotation matrix (9 values, row-major)")
        return ToolParameters(mass=float(d["mass"]), com=_vec3(d.get("com"), "com"),
                              force_offset=_vec3(d.get("force_offset"), "force_offset"),
                              torque_offset=_vec3(d.get("torque_offset"), "torque_offset"),
                              rotation=tuple(tuple(float(x) for x in row) for row in rot))


def _vec3(v: Any, what: str) -> tuple[float, float, float]:
    arr = np.zeros(3) if v is None else np.asarray(v, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ToolGravityError(f"physical model: {what} needs 3 finite values")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class PhysicalFit:
    """A fitted `ToolParameters` with its residuals (reading frame) and the rank information of the force fit."""

    params: ToolParameters
    residual: np.ndarray  # [N, 6] measured - predicted (moments NaN when not fitted)
    rank: int  # rank of the gravity directions (3: the rotation is determined)

    @property
    def rms(self) -> np.ndarray:
        return np.sqrt(np.nanmean(self.residual ** 2, axis=0))


def fit_physical(g_mount: np.ndarray, wrench: np.ndarray, *, com: Literal["full", "axis", "none"] = "full",
                 rotation: Literal["fit", "fixed"] = "fit", rotation0: np.ndarray | None = None,
                 moments: bool = True, refine: bool = False, moment_weight: float = 10.0) -> PhysicalFit:
    """Least-squares identification of the tool and the sensor's offsets and mounting rotation.

    g_mount [N, 3]: gravity in the mount frame (m/s², `gravity_in_mount`); wrench [N, 6]: readings without
    interaction (reading frame). Sequential, as a well-kept identification does it (and as the upstream LSM of
    the ft_gravity_calib data): (1) forces: f = A g + f_0 by linear least squares, then A = m Q^T by the polar
    decomposition (with `rotation="fixed"`, Q = rotation0 and only m, f_0 are fitted) followed by a nonlinear
    least-squares polish of (m, Q, f_0) (scipy least_squares); (2) moments, linear given m and Q:
    t = c x (m Q^T g) + t_0 with c in 3-D (`com="full"`), on the sensor z axis only (`"axis"`, the upstream
    model) or c = 0 (`"none"`). `refine` then fits all 13 parameters jointly (moments weighted by
    `moment_weight`, 1/m). Needs gravity directions that span 3-D for a fitted rotation (raises otherwise).
    """
    from scipy.optimize import least_squares

    G = np.asarray(g_mount, dtype=float).reshape(-1, 3)
    W = np.asarray(wrench, dtype=float).reshape(-1, 6)
    N = G.shape[0]
    if W.shape[0] != N:
        raise ToolGravityError(f"fit_physical: {N} gravity rows but {W.shape[0]} wrench rows")
    if N < 4:
        raise ToolGravityError(f"fit_physical: needs at least 4 poses, got {N}")
    Gc = G - G.mean(axis=0)
    sv = np.linalg.svd(Gc, compute_uv=False)
    rank = int(np.sum(sv > 1e-6 * max(sv[0], 1e-300)))
    F = W[:, :3]
    Q0 = np.eye(3) if rotation0 is None else np.asarray(rotation0, dtype=float)
    if rotation == "fixed":
        gr = G @ Q0
        A = np.zeros((3 * N, 4))
        A[:, 0] = gr.reshape(-1)
        A[:, 1:] = np.tile(np.eye(3), (N, 1))
        x = np.linalg.lstsq(A, F.reshape(-1), rcond=None)[0]
        mass, Q, f0 = float(x[0]), Q0, x[1:]
    else:
        if rank < 3:
            raise ToolGravityError(f"fit_physical: the gravity directions span only {rank} dimension(s); the "
                                   "sensor rotation needs orientations spread over the sphere (or pass "
                                   "rotation='fixed')")
        X = np.concatenate([G, np.ones((N, 1))], axis=1)
        B = np.linalg.lstsq(X, F, rcond=None)[0]  # F = G A^T + f0: B = [A^T; f0]
        A = B[:3].T
        Qt = nearest_rotation(A)  # A ≈ m Q^T
        mass = float(np.trace(Qt.T @ A) / 3.0)
        Q = Qt.T
        f0 = B[3]

        def force_res(p: np.ndarray) -> np.ndarray:
            Qp = rotvec_to_matrix(p[1:4]) @ Q
            return ((p[0] * (G @ Qp) + p[4:7]) - F).reshape(-1)

        sol = least_squares(force_res, np.concatenate([[mass], np.zeros(3), f0]), method="lm", xtol=1e-14,
                            ftol=1e-14, gtol=1e-14)
        mass, Q, f0 = float(sol.x[0]), rotvec_to_matrix(sol.x[1:4]) @ Q, sol.x[4:7]
    if mass < 0:  # a sign flip is absorbed by a rotation of pi; keep m > 0
        raise ToolGravityError(f"fit_physical: negative mass {mass:g} kg: gravity and readings disagree in sign "
                               "(check the frames)")
    fg = mass * (G @ Q)
    c = np.zeros(3)
    t0 = np.zeros(3)
    if moments:
        M = W[:, 3:]
        S = -_skew_batch(fg)  # c x fg = -fg x c = -[fg]x c
        if com == "full":
            cols = S
        elif com == "axis":
            cols = S[:, :, 2:3]
        else:
            cols = np.zeros((N, 3, 0))
        k = cols.shape[2]
        A = np.concatenate([cols, np.tile(np.eye(3), (N, 1, 1))], axis=2).reshape(3 * N, k + 3)
        x = np.linalg.lstsq(A, M.reshape(-1), rcond=None)[0]
        if com == "full":
            c = x[:3]
        elif com == "axis":
            c = np.array([0.0, 0.0, x[0]])
        t0 = x[k:]
    params = ToolParameters(mass=mass, com=_vec3(c, "com"), force_offset=_vec3(f0, "f0"),
                            torque_offset=_vec3(t0, "t0"),
                            rotation=tuple(tuple(float(v) for v in row) for row in Q))
    if refine and moments:
        base_Q = Q

        def unpack(p: np.ndarray) -> ToolParameters:
            Qp = rotvec_to_matrix(p[1:4]) @ base_Q
            cc = p[4:7] if com == "full" else (np.array([0, 0, p[6]]) if com == "axis" else np.zeros(3))
            return ToolParameters(mass=float(p[0]), com=_vec3(cc, "com"), force_offset=_vec3(p[7:10], "f0"),
                                  torque_offset=_vec3(p[10:13], "t0"),
                                  rotation=tuple(tuple(float(v) for v in row) for row in Qp))

        def res(p: np.ndarray) -> np.ndarray:
            r = unpack(p).predict_from_gravity(G) - W
            r[:, 3:] *= moment_weight
            return r.reshape(-1)

        p0 = np.concatenate([[mass], np.zeros(3), c, f0, t0])
        if rotation == "fixed":
            raise ToolGravityError("fit_physical: refine needs rotation='fit'")
        sol = least_squares(res, p0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
        params = unpack(sol.x)
    pred = params.predict_from_gravity(G)
    residual = W - pred
    if not moments:
        residual[:, 3:] = np.nan
    return PhysicalFit(params=params, residual=residual, rank=rank)


# --- seed 003 eq. 4: curve fitting ----------------------------------------------------------------------------------

def tool_angles(g_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """seed 003 Fig. 3 angles (theta_1, theta_2) of the tool direction from gravity in the nominal sensor frame.

    The unit gravity direction is u = (-sin th1 cos th2, -sin th1 sin th2, cos th1): th1 in [0, pi] is the angle
    between the sensor z axis and the downward vertical, th2 the azimuth about z, so that eq. 4 with d = 0 and
    no offsets is exactly m g u.
    """
    u = np.asarray(g_sensor, dtype=float).reshape(-1, 3)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    th1 = np.arccos(np.clip(u[:, 2], -1.0, 1.0))
    th2 = np.arctan2(-u[:, 1], -u[:, 0])
    return th1, th2


@dataclass(frozen=True)
class CurveFit:
    """seed 003 eq. 4, the curve-fitting model of the tool's gravity forces.

    F_x = -m g sin th1 cos(th2 + d) + a, F_y = -m g sin th1 sin(th2 + d) + b, F_z = m g cos th1 + c (g = 9.8 as
    in the paper). Forces only: eq. 4 has no moments.
    """

    mass: float
    a: float
    b: float
    c: float
    d: float
    g: float = SEED003_G

    def predict_angles(self, th1: np.ndarray, th2: np.ndarray) -> np.ndarray:
        mg = self.mass * self.g
        return np.stack([-mg * np.sin(th1) * np.cos(th2 + self.d) + self.a,
                         -mg * np.sin(th1) * np.sin(th2 + self.d) + self.b,
                         mg * np.cos(th1) + self.c], axis=1)

    def predict(self, g_sensor: np.ndarray) -> np.ndarray:
        """Forces [N, 3] from gravity in the nominal sensor frame [N, 3]."""
        return self.predict_angles(*tool_angles(g_sensor))

    def to_dict(self) -> dict[str, float]:
        return {"mass": self.mass, "a": self.a, "b": self.b, "c": self.c, "d": self.d, "g": self.g}


def fit_curve(th1: np.ndarray, th2: np.ndarray, forces: np.ndarray, g: float = SEED003_G) -> CurveFit:
    """Nonlinear least squares of eq. 4's (m, a, b, c, d) on readings without interaction (scipy least_squares).

    Started from the linear solution (eq. 4 is linear in m g cos d, m g sin d, a, b, c except for the shared m);
    d is wrapped into (-pi, pi].
    """
    from scipy.optimize import least_squares

    th1 = np.asarray(th1, dtype=float).reshape(-1)
    th2 = np.asarray(th2, dtype=float).reshape(-1)
    F = np.asarray(forces, dtype=float).reshape(-1, 3)
    N = th1.shape[0]
    if N < 5:
        raise ToolGravityError(f"fit_curve: eq. 4 has 5 parameters, got {N} samples")
    s1, c1 = np.sin(th1), np.cos(th1)
    # Linear init: F_x = -s1 (P cos th2 - S sin th2) + a, F_y = -s1 (P sin th2 + S cos th2) + b, P = mg cos d.
    A = np.zeros((2 * N, 4))
    A[0::2, 0], A[0::2, 1], A[0::2, 2] = -s1 * np.cos(th2), s1 * np.sin(th2), 1.0
    A[1::2, 0], A[1::2, 1], A[1::2, 3] = -s1 * np.sin(th2), -s1 * np.cos(th2), 1.0
    x = np.linalg.lstsq(A, F[:, :2].reshape(-1), rcond=None)[0]
    mg_z, c0 = np.linalg.lstsq(np.stack([c1, np.ones(N)], axis=1), F[:, 2], rcond=None)[0]
    mg_xy = float(np.hypot(x[0], x[1]))
    mg0 = mg_xy if mg_xy > 1e-9 else abs(float(mg_z))
    p0 = np.array([mg0 / g, x[2], x[3], c0, np.arctan2(x[1], x[0])])

    def res(p: np.ndarray) -> np.ndarray:
        return (CurveFit(p[0], p[1], p[2], p[3], p[4], g).predict_angles(th1, th2) - F).reshape(-1)

    sol = least_squares(res, p0, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    m, a, b, c, d = (float(v) for v in sol.x)
    if m < 0:
        m, d = -m, d + np.pi
    d = float((d + np.pi) % (2 * np.pi) - np.pi)
    return CurveFit(m, a, b, c, d, g)


# --- the SVD calibration (seed 003 §3.2, eq. 12) --------------------------------------------------------------------

@dataclass(frozen=True)
class KabschResult:
    """R, t minimising sum |y_i - (R x_i + t)|².

    Also: the singular values of the centred cross-covariance; whether the plain SVD solution was a reflection
    (det -1) and was corrected to the best proper rotation; the pairs used.
    """

    rotation: np.ndarray
    translation: np.ndarray
    singular_values: np.ndarray
    reflection_corrected: bool
    rms: float
    n_pairs: int = 0


def kabsch(x: np.ndarray, y: np.ndarray, *, min_pairs: int = 3, collinear_ratio: float = 1e-3) -> KabschResult:
    """Rotation and offset y ≈ R x + t by SVD (Kabsch/Umeyama, no scale), reflections corrected.

    x, y [N, 3]: paired vectors (here: compensated sensor forces and the robot's own force estimate). Raises
    `DegenerateCalibration` with fewer than `min_pairs` pairs or when the centred x (or y) points lie on a line
    (second singular value below `collinear_ratio` times the first): a rotation about that line would be free.
    Coplanar points (rank 2) still determine the rotation; the det correction picks the proper one.
    """
    X = np.asarray(x, dtype=float).reshape(-1, 3)
    Y = np.asarray(y, dtype=float).reshape(-1, 3)
    if X.shape != Y.shape:
        raise DegenerateCalibration(f"{X.shape[0]} sensor vectors but {Y.shape[0]} robot vectors: pair them 1:1")
    N = X.shape[0]
    if N < min_pairs:
        raise DegenerateCalibration(f"needs at least {min_pairs} paired readings, got {N}; push the tool in at "
                                    "least three directions")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise DegenerateCalibration("the paired readings contain NaN or Inf")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    for name, P in (("sensor", Xc), ("robot", Yc)):
        s = np.linalg.svd(P, compute_uv=False)
        if s[0] <= 1e-12 or s[1] < collinear_ratio * s[0]:
            raise DegenerateCalibration(
                f"the {name} force vectors are collinear (singular values {s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g}): "
                "all pushes along one line leave the rotation about it free; push in at least two directions "
                "that are not parallel")
    H = Xc.T @ Yc  # sum x_c y_c^T
    U, S, Vt = np.linalg.svd(H)
    d = float(np.sign(np.linalg.det(Vt.T @ U.T))) or 1.0
    D = np.diag([1.0, 1.0, d])
    R = Vt.T @ D @ U.T
    t = my - R @ mx
    r = Y - (X @ R.T + t)
    return KabschResult(rotation=R, translation=t, singular_values=S, reflection_corrected=d < 0,
                        rms=float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))), n_pairs=N)


@dataclass(frozen=True)
class Calibration:
    """seed 003 eq. 12, F_h = R (F_S - F_gravity) + t, extended to the moments at the flange origin.

    rotation R: the reading frame's axes in the flange frame; force_offset t (N); torque_offset (N·m);
    sensor_position p: the sensor origin in the flange frame (m, from the robot description), so that
    M_h = R (M_S - M_gravity) + p x R (F_S - F_gravity) + torque_offset.
    """

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    force_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    torque_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    sensor_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    source: str = "svd"

    def apply(self, compensated: np.ndarray) -> np.ndarray:
        """Interaction wrench [N, 6] at the flange origin, flange axes, from compensated readings [N, 6]."""
        w = np.asarray(compensated, dtype=float).reshape(-1, 6)
        R = np.asarray(self.rotation, dtype=float)
        f = w[:, :3] @ R.T
        m = w[:, 3:] @ R.T + np.cross(np.asarray(self.sensor_position, dtype=float), f)
        return np.concatenate([f + self.force_offset, m + self.torque_offset], axis=1)

    def to_dict(self) -> dict[str, Any]:
        return {"rotation": [float(x) for x in np.asarray(self.rotation).reshape(-1)],
                "force_offset": [float(x) for x in self.force_offset],
                "torque_offset": [float(x) for x in self.torque_offset],
                "sensor_position": [float(x) for x in self.sensor_position], "source": self.source}

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> Calibration:
        R = np.asarray(d.get("rotation", np.eye(3).reshape(-1)), dtype=float).reshape(3, 3)
        if abs(np.linalg.det(R) - 1.0) > 1e-6 or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ToolGravityError("calibration: rotation is not a rotation matrix (9 values, row-major)")
        return Calibration(rotation=R, force_offset=np.asarray(_vec3(d.get("force_offset"), "force_offset")),
                           torque_offset=np.asarray(_vec3(d.get("torque_offset"), "torque_offset")),
                           sensor_position=np.asarray(_vec3(d.get("sensor_position"), "sensor_position")),
                           source=str(d.get("source", "svd")))


def fit_calibration(compensated: np.ndarray, robot_wrench: np.ndarray, sensor_position: np.ndarray | None = None,
                    *, min_force: float = 0.0, **kabsch_kwargs: Any) -> tuple[Calibration, KabschResult]:
    """The SVD calibration from paired compensated sensor readings and the robot's own wrench estimate.

    compensated [N, 6] (or [N, 3]): raw reading minus the tool gravity; robot_wrench [N, 6] (or [N, 3]) at the
    flange. Pairs whose compensated force is below `min_force` N are left out (no direction, only noise).
    """
    S = np.asarray(compensated, dtype=float)
    Rw = np.asarray(robot_wrench, dtype=float)
    fs, fr = S[:, :3], Rw[:, :3]
    keep = np.linalg.norm(fs, axis=1) >= min_force
    res = kabsch(fs[keep], fr[keep], **kabsch_kwargs)
    cal = Calibration(rotation=res.rotation, force_offset=res.translation,
                      sensor_position=np.zeros(3) if sensor_position is None else np.asarray(sensor_position),
                      source="svd")
    return cal, res


# --- gravity models at run time ------------------------------------------------------------------------------------

class PhysicalGravity:
    """Tool gravity (reading frame, offsets included) from `ToolParameters`."""

    kind = "physical"

    def __init__(self, params: ToolParameters):
        self.params = params

    def predict(self, R: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        return self.params.predict(R, gravity_base)


class NetworkGravity:
    """Tool gravity (reading frame, offsets included) from an ONNX network of the orientation features."""

    kind = "network"

    def __init__(self, session: Any, representation: str, x_mean: Sequence[float], x_std: Sequence[float],
                 y_mean: Sequence[float], y_std: Sequence[float], input_name: str | None = None,
                 output_name: str | None = None):
        self.session = session
        self.representation = representation
        k = REPRESENTATIONS.get(representation)
        if k is None:
            feature_names(representation)
        self.x_mean = np.asarray(x_mean, dtype=float)
        self.x_inv_std = 1.0 / np.asarray(x_std, dtype=float)
        self.y_mean = np.asarray(y_mean, dtype=float)
        self.y_std = np.asarray(y_std, dtype=float)
        if self.x_mean.shape != (k,) or self.x_inv_std.shape != (k,):
            raise ToolGravityError(f"network: representation {representation} has {k} inputs, the normaliser "
                                   f"{self.x_mean.size}")
        if self.y_mean.shape != (6,) or self.y_std.shape != (6,):
            raise ToolGravityError("network: the output scale needs 6 values (f_x..m_z)")
        self.input_name = input_name or session.get_inputs()[0].name
        self.output_name = output_name or session.get_outputs()[0].name

    def features(self, R: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        return orientation_features(R, gravity_base, self.representation)

    def predict_features(self, X: np.ndarray) -> np.ndarray:
        z = ((X - self.x_mean) * self.x_inv_std).astype(np.float32)
        y = self.session.run([self.output_name], {self.input_name: z})[0]
        return y.astype(np.float64) * self.y_std + self.y_mean

    def predict(self, R: np.ndarray, gravity_base: np.ndarray) -> np.ndarray:
        return self.predict_features(self.features(R, gravity_base))


class ToolGravityEstimator(Estimator):
    """Interaction wrench at the flange from a wrist F/T sensor: F_h = R (F_S - F_gravity(orientation)) + t.

    Needs `ft` (the raw reading, sensor frame) and q (flange orientation by forward kinematics); gravity from
    `inputs.gravity`. FLAG_OUT_OF_RANGE marks readings beyond the sensor's rated range (robot YAML
    `sensing.ft_sensor`) or orientation features outside the training range (valid_ranges "orientation"), both
    strict; `WrenchEstimate.out_of_range` names them per sample (the orientation features of the representation,
    then ft_f_x..ft_m_z). The estimate carries no calibrated sigma.
    """

    kind = "tool-gravity"

    def __init__(self, robot: Robot, gravity: PhysicalGravity | NetworkGravity, calibration: Calibration,
                 feature_range: tuple[np.ndarray, np.ndarray] | None = None, name: str = "tool-gravity"):
        super().__init__(robot)
        self.physics = Physics(robot)
        self.gravity = gravity
        self.calibration = calibration
        self.feature_range = feature_range
        self.name = name
        ft = robot.description.sensing.ft_sensor if robot.description.sensing is not None else None
        self.ft_range = None if ft is None else np.array([ft.force_range] * 3 + [ft.torque_range] * 3)
        parts = []
        if isinstance(gravity, NetworkGravity) and feature_range is not None:
            parts.append(InputEnvelope(tuple(feature_names(gravity.representation)), *feature_range))
        if self.ft_range is not None:
            parts.append(InputEnvelope(tuple(f"ft_{a}" for a in WRENCH_AXES), -self.ft_range, self.ft_range))
        #: What is range-checked, in mask order: the network's orientation features, then the F/T reading.
        self.envelope = InputEnvelope.concat(parts) if parts else None

    def flange_rotation(self, q: np.ndarray) -> np.ndarray:
        return self.physics.frame_pose(q, "flange")[:, :3, :3]

    def tool_gravity(self, inputs: JointInputs) -> np.ndarray:
        """The tool-gravity reading [N, 6] (reading frame, offsets included) at the batch's poses."""
        assert inputs.gravity is not None
        return self.gravity.predict(self.flange_rotation(inputs.q), inputs.gravity)

    def _estimate(self, inputs: JointInputs) -> WrenchEstimate:
        inputs.require(self.kind, "ft")
        assert inputs.ft is not None and inputs.gravity is not None
        R = self.flange_rotation(inputs.q)
        flags = np.zeros(inputs.n_samples, dtype=np.int64)
        checked = []
        if isinstance(self.gravity, NetworkGravity):
            X = self.gravity.features(R, inputs.gravity)
            grav = self.gravity.predict_features(X)
            if self.feature_range is not None:
                checked.append(X)
        else:
            grav = self.gravity.predict(R, inputs.gravity)
        if self.ft_range is not None:
            checked.append(inputs.ft)
        mask = None
        if self.envelope is not None:
            mask = self.envelope.mask(np.concatenate(checked, axis=1) if len(checked) > 1 else checked[0])
            flags |= np.where(mask.any(axis=1), FLAG_OUT_OF_RANGE, 0)
        wrench = self.calibration.apply(inputs.ft - grav)
        return WrenchEstimate(wrench=wrench, frame="flange", flags=flags, out_of_range=mask,
                              input_channels=() if self.envelope is None else self.envelope.channels)

    def describe(self) -> dict[str, Any]:
        out = super().describe() | {"name": self.name, "gravity_model": self.gravity.kind,
                                    "calibration": self.calibration.source}
        if isinstance(self.gravity, NetworkGravity):
            out["representation"] = self.gravity.representation
        return out


def from_manifest(robot: Robot, manifest: Any, bundle_dir: Any) -> ToolGravityEstimator:
    """A ToolGravityEstimator from a verified `tool-gravity` bundle.

    settings: `gravity_model` "network" (an ONNX network with role `tool_gravity`, the manifest's normaliser and
    output_scale, `representation` naming the orientation features) or "physical" (`physical`: a
    `ToolParameters.to_dict()`); `calibration`: a `Calibration.to_dict()`. The output frame must be "flange".
    """
    bundle_dir = Path(bundle_dir)
    s = dict(manifest.settings)
    if manifest.output_frame != "flange":
        raise ToolGravityError(f"tool-gravity bundles answer at the flange, manifest says {manifest.output_frame}")
    if "calibration" not in s:
        raise ToolGravityError("tool-gravity bundle: settings.calibration is missing")
    calibration = Calibration.from_dict(s["calibration"])
    kind = s.get("gravity_model", "network")
    feature_range = None
    gravity: PhysicalGravity | NetworkGravity
    if kind == "physical":
        if "physical" not in s:
            raise ToolGravityError("tool-gravity bundle: gravity_model physical needs settings.physical")
        gravity = PhysicalGravity(ToolParameters.from_dict(s["physical"]))
    elif kind == "network":
        from service.bundles.manifest import sha256_file

        rep = str(s.get("representation", "6d"))
        names = feature_names(rep)
        feats = manifest.features
        if feats is None or list(feats.names) != names:
            raise ToolGravityError(f"tool-gravity bundle: features must be {names} for representation {rep}")
        if manifest.normaliser is None or manifest.output_scale is None:
            raise ToolGravityError("tool-gravity bundle: a network needs a normaliser and an output_scale")
        if manifest.normaliser.kind != "standard":
            raise ToolGravityError("tool-gravity bundle: only the 'standard' normaliser is supported")
        nets = {n.role: n for n in manifest.networks}
        role = str(s.get("network_role", "tool_gravity"))
        if role not in nets:
            raise ToolGravityError(f"tool-gravity bundle: no network with role {role!r}; roles: "
                                   f"{', '.join(sorted(nets)) or 'none'}")
        net = nets[role]
        path = bundle_dir / net.file
        if not path.is_file() or sha256_file(path) != net.sha256:
            raise ToolGravityError(f"tool-gravity bundle: network file {net.file} missing or not matching its sha256")
        from service.estimators.static_dnn import make_session

        gravity = NetworkGravity(make_session(path), rep, manifest.normaliser.mean, manifest.normaliser.std,
                                 manifest.output_scale.mean, manifest.output_scale.std, net.input_name,
                                 net.output_name)
        vr = manifest.valid_ranges.get("orientation")
        if vr:
            arr = np.asarray(vr, dtype=float)
            k = len(names)
            if arr.shape != (2 * k,):
                raise ToolGravityError(f"valid_ranges.orientation needs {2 * k} values (min..., max...)")
            feature_range = (arr[:k], arr[k:])
    else:
        raise ToolGravityError(f"tool-gravity bundle: gravity_model {kind!r}; known: network, physical")
    return ToolGravityEstimator(robot, gravity, calibration, feature_range, name=manifest.name)


__all__ = ["ToolGravityEstimator", "ToolParameters", "PhysicalFit", "fit_physical", "CurveFit", "fit_curve",
           "tool_angles", "kabsch", "KabschResult", "Calibration", "fit_calibration", "DegenerateCalibration",
           "ToolGravityError", "orientation_features", "feature_names", "gravity_in_mount", "euler_zyx",
           "rotation_angle_deg", "rotvec_to_matrix", "nearest_rotation", "rot_z", "REPRESENTATIONS",
           "PhysicalGravity", "NetworkGravity", "from_manifest"]
