"""Batched kinematics and dynamics over Pinocchio.

Every method takes a batch: joint arrays are [N, n] (a single [n] sample is accepted and returns a batch of 1),
gravity is [3] or [N, 3] in base coordinates (m/s²), wrenches are [N, 6] = (f_x, f_y, f_z, m_x, m_y, m_z) in N and
N·m. Sign conventions (those of Pinocchio and of seed 000 eq. 1-3):
- measured joint torque = what the actuators exert: tau = M(q) qdd + C(q, qd) qd + g(q) - J^T F_ext;
- F_ext is the wrench the environment exerts on the robot at a frame's origin, expressed in that frame
  (`local`) unless stated otherwise; tau_ext = J^T F_ext is the joint torque it causes.
Jacobians: `local` maps qd to the frame's twist (v, w) in the frame's own axes; `base` to the velocity of the
frame's origin and its angular velocity in base axes (Pinocchio's LOCAL_WORLD_AALIGNED) — the geometric Jacobian.
"""

from __future__ import annotations

import threading
from typing import Literal

import numpy as np
import pinocchio as pin

from service.errors import JointCountMismatch, NonFiniteInput, ShapeError
from service.robots.robot import Robot

STANDARD_GRAVITY = np.array([0.0, 0.0, -9.80665])  # m/s², level base, z up
Reference = Literal["local", "base"]

_REFERENCE = {"local": pin.ReferenceFrame.LOCAL, "base": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED}


def as_joint_batch(x: np.ndarray | list[float], dof: int, what: str = "q") -> np.ndarray:
    """Validate a joint array: [N, dof] float64 (a [dof] vector becomes [1, dof]); finite values only."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise ShapeError(what, f"[N, {dof}]", arr.shape)
    if arr.shape[1] != dof:
        raise JointCountMismatch(what, dof, arr.shape[1])
    if not np.all(np.isfinite(arr)):
        bad = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise NonFiniteInput(what, bad)
    return np.ascontiguousarray(arr)


def as_vector_batch(x: np.ndarray | list[float] | None, n_samples: int, width: int, what: str,
                    default: np.ndarray | None = None) -> np.ndarray:
    """Validate a per-sample vector: [width] broadcast to [N, width], or [N, width]; finite values only."""
    if x is None:
        if default is None:
            raise ShapeError(what, f"[N, {width}]", ())
        x = default
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 1:
        if arr.shape[0] != width:
            raise ShapeError(what, f"[{width}] or [N, {width}]", arr.shape)
        arr = np.broadcast_to(arr, (n_samples, width))
    elif arr.ndim != 2 or arr.shape != (n_samples, width):
        raise ShapeError(what, f"[{n_samples}, {width}]", arr.shape)
    if not np.all(np.isfinite(arr)):
        bad = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise NonFiniteInput(what, bad)
    return arr


class _ThreadState:
    """One thread's Pinocchio model copy, data and current gravity: methods mutate all three.

    `gravity_key` is the current gravity as a list of floats: comparing it with `g.tolist()` is the cheap test of
    whether a sample's gravity differs from the model's (same semantics as `np.array_equal`).
    """

    __slots__ = ("model", "data", "gravity", "gravity_key")

    def __init__(self, model: pin.Model):
        self.model = model.copy()
        self.data = self.model.createData()
        self.gravity = STANDARD_GRAVITY.copy()
        self.gravity_key = self.gravity.tolist()
        self.model.gravity.linear = self.gravity


class Physics:
    """Kinematics and dynamics of one robot; thread-safe: each thread works on its own model copy and data.

    (Gravity is set on the model per call and Pinocchio's data is scratch space, so threads must not share them.)
    """

    def __init__(self, robot: Robot, model: pin.Model | None = None):
        """Physics of `robot`; `model` overrides its Pinocchio model (the twin's perturbed 'true' robot)."""
        self.robot = robot
        self._template = (robot.model if model is None else model).copy()
        self._local = threading.local()
        self.dof = robot.dof
        self.flange_id = self._template.getFrameId("flange")
        self.tool_id = self._template.getFrameId("tool")

    def _state(self) -> _ThreadState:
        st = getattr(self._local, "st", None)
        if st is None:
            st = self._local.st = _ThreadState(self._template)
        return st

    @property
    def model(self) -> pin.Model:
        """The calling thread's Pinocchio model (a copy of the robot's; gravity as the last call set it)."""
        return self._state().model

    @property
    def data(self) -> pin.Data:
        return self._state().data

    # --- helpers -------------------------------------------------------------------------------------------------
    def frame_id(self, frame: str) -> int:
        if frame in ("flange", "tool"):
            return self.flange_id if frame == "flange" else self.tool_id
        if not self.model.existFrame(frame):
            names = [f.name for f in self.model.frames]
            raise ShapeError(f"frame {frame!r} (known: flange, tool, {', '.join(names[:8])}...)", "a frame name", ())
        return self.model.getFrameId(frame)

    def _set_gravity(self, g: np.ndarray, st: _ThreadState | None = None) -> None:
        st = self._state() if st is None else st
        key = g.tolist()
        if key != st.gravity_key:
            st.gravity = np.array(g, dtype=float)
            st.gravity_key = st.gravity.tolist()
            st.model.gravity.linear = st.gravity

    def _gravity_setter(self, g: np.ndarray) -> tuple[_ThreadState, bool]:
        """(thread state, whether gravity varies over the batch g [N, 3]); a constant gravity is set here, once."""
        st = self._state()
        if g.shape[0] == 0:
            return st, False
        if g.shape[0] == 1 or g.strides[0] == 0 or bool((g == g[0]).all()):
            self._set_gravity(g[0], st)
            return st, False
        return st, True

    def _checked(self, q: np.ndarray, gravity_base: np.ndarray | None, checked: bool) -> tuple[np.ndarray, np.ndarray]:
        if checked:
            q = as_joint_batch(q, self.dof)
            return q, as_vector_batch(gravity_base, q.shape[0], 3, "gravity", STANDARD_GRAVITY)
        assert gravity_base is not None, "checked=False needs the gravity batch"
        return q, gravity_base

    # --- kinematics ----------------------------------------------------------------------------------------------
    def joint_frames(self, q: np.ndarray, *, checked: bool = True) -> np.ndarray:
        """Poses of joint frames 1..n and of the flange in the base frame, [N, n+1, 4, 4] (m).

        `checked=False` skips the validation of q (the caller guarantees [N, n] float64, finite).
        """
        if checked:
            q = as_joint_batch(q, self.dof)
        out = np.empty((q.shape[0], self.dof + 1, 4, 4))
        model, data = self.model, self.data
        for i in range(q.shape[0]):
            pin.forwardKinematics(model, data, q[i])
            for j in range(1, model.njoints):
                out[i, j - 1] = data.oMi[j].homogeneous
            out[i, self.dof] = pin.updateFramePlacement(model, data, self.flange_id).homogeneous
        return out

    def frame_pose(self, q: np.ndarray, frame: str = "flange") -> np.ndarray:
        """Pose of `frame` in the base frame, [N, 4, 4] (m)."""
        q = as_joint_batch(q, self.dof)
        fid = self.frame_id(frame)
        out = np.empty((q.shape[0], 4, 4))
        for i in range(q.shape[0]):
            pin.forwardKinematics(self.model, self.data, q[i])
            out[i] = pin.updateFramePlacement(self.model, self.data, fid).homogeneous
        return out

    def jacobian(self, q: np.ndarray, frame: str = "flange", reference: Reference = "local", *,
                 checked: bool = True) -> np.ndarray:
        """Frame Jacobian [N, 6, n]: rows (v_x, v_y, v_z, w_x, w_y, w_z) in m/s and rad/s per unit qd.

        `checked=False` skips the validation of q (the caller guarantees [N, n] float64, finite).
        """
        if checked:
            q = as_joint_batch(q, self.dof)
        fid = self.frame_id(frame)
        ref = _REFERENCE[reference]
        out = np.empty((q.shape[0], 6, self.dof))
        model, data = self.model, self.data
        for i in range(q.shape[0]):
            out[i] = pin.computeFrameJacobian(model, data, q[i], fid, ref)
        return out

    def reach(self, q: np.ndarray) -> np.ndarray:
        """Shoulder-to-wrist distance (m), seed 000 §3.3: |p_wrist - p_shoulder| between the robot's reach joints."""
        q = as_joint_batch(q, self.dof)
        shoulder, wrist = self.robot.reach_joints
        out = np.empty(q.shape[0])
        for i in range(q.shape[0]):
            pin.forwardKinematics(self.model, self.data, q[i])
            out[i] = np.linalg.norm(self.data.oMi[wrist].translation - self.data.oMi[shoulder].translation)
        return out

    def max_reach(self, n_samples: int = 4000, seed: int = 0) -> float:
        """Largest shoulder-to-wrist distance over random configurations (m): the normaliser of 'reach %'."""
        q = self.robot.random_configurations(n_samples, np.random.default_rng(seed))
        return float(self.reach(q).max())

    def condition_number(self, q: np.ndarray, frame: str = "flange", part: str = "full") -> np.ndarray:
        """Condition number sigma_max / sigma_min of the base-frame Jacobian (`full`, `linear` or `angular` rows)."""
        J = self.jacobian(q, frame, "base")
        J = {"full": J, "linear": J[:, :3], "angular": J[:, 3:]}[part]
        s = np.linalg.svd(J, compute_uv=False)
        with np.errstate(divide="ignore"):
            return np.where(s[:, -1] > 0, s[:, 0] / s[:, -1], np.inf)

    def manipulability(self, q: np.ndarray, frame: str = "flange") -> np.ndarray:
        """Yoshikawa manipulability sqrt(det(J J^T)) (sqrt(det(J^T J)) when n < 6) of the base-frame Jacobian."""
        J = self.jacobian(q, frame, "base")
        s = np.linalg.svd(J, compute_uv=False)
        return np.prod(s, axis=1)

    # --- statics and dynamics ------------------------------------------------------------------------------------
    def gravity_torque(self, q: np.ndarray, gravity_base: np.ndarray | None = None, *,
                       checked: bool = True) -> np.ndarray:
        """Static gravity torques g(q) in N·m (N), [N, n], for gravity `gravity_base` (m/s², base frame).

        `checked=False` skips the validation (the caller guarantees q [N, n] and gravity [N, 3], float64, finite).
        """
        q, g = self._checked(q, gravity_base, checked)
        out = np.empty_like(q)
        st, varies = self._gravity_setter(g)
        model, data = st.model, st.data
        for i in range(q.shape[0]):
            if varies:
                self._set_gravity(g[i], st)
            out[i] = pin.computeGeneralizedGravity(model, data, q[i])
        return out

    def gravity_and_jacobian(self, q: np.ndarray, gravity_base: np.ndarray | None = None, frame: str = "flange",
                             reference: Reference = "local", *, checked: bool = True,
                             ) -> tuple[np.ndarray, np.ndarray]:
        """g(q) [N, n] (N·m, N) and the frame Jacobian [N, 6, n] in one pass: the static estimators' hot path.

        The same numbers as `gravity_torque` and `jacobian` (the same Pinocchio calls per sample).
        `checked=False` skips the validation (the caller guarantees q [N, n] and gravity [N, 3], float64, finite).
        """
        q, g = self._checked(q, gravity_base, checked)
        fid, ref = self.frame_id(frame), _REFERENCE[reference]
        tau_g = np.empty_like(q)
        J = np.empty((q.shape[0], 6, self.dof))
        st, varies = self._gravity_setter(g)
        model, data = st.model, st.data
        for i in range(q.shape[0]):
            if varies:
                self._set_gravity(g[i], st)
            tau_g[i] = pin.computeGeneralizedGravity(model, data, q[i])
            J[i] = pin.computeFrameJacobian(model, data, q[i], fid, ref)
        return tau_g, J

    def gravity_jacobian_pose(self, q: np.ndarray, gravity_base: np.ndarray | None = None, frame: str = "flange",
                              reference: Reference = "local", *, checked: bool = True,
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`gravity_and_jacobian` plus the frame's pose in the base frame [N, 4, 4] (m), as `frame_pose` gives it."""
        q, g = self._checked(q, gravity_base, checked)
        fid, ref = self.frame_id(frame), _REFERENCE[reference]
        N = q.shape[0]
        tau_g = np.empty_like(q)
        J = np.empty((N, 6, self.dof))
        T = np.empty((N, 4, 4))
        st, varies = self._gravity_setter(g)
        model, data = st.model, st.data
        for i in range(N):
            if varies:
                self._set_gravity(g[i], st)
            tau_g[i] = pin.computeGeneralizedGravity(model, data, q[i])
            J[i] = pin.computeFrameJacobian(model, data, q[i], fid, ref)
            pin.forwardKinematics(model, data, q[i])
            T[i] = pin.updateFramePlacement(model, data, fid).homogeneous
        return tau_g, J, T

    def external_torque(self, q: np.ndarray, wrench: np.ndarray, frame: str = "flange",
                        reference: Reference = "local") -> np.ndarray:
        """tau_ext = J(q)^T F (N·m), [N, n], for a wrench F [N, 6] at `frame`'s origin in `reference` axes."""
        q = as_joint_batch(q, self.dof)
        F = as_vector_batch(wrench, q.shape[0], 6, "wrench")
        J = self.jacobian(q, frame, reference)
        return np.einsum("nij,ni->nj", J, F)

    def rnea(self, q: np.ndarray, qd: np.ndarray | None = None, qdd: np.ndarray | None = None,
             gravity_base: np.ndarray | None = None, wrench: np.ndarray | None = None,
             frame: str = "flange") -> np.ndarray:
        """Inverse dynamics tau = M qdd + C qd + g - J^T F_ext (N·m, N), [N, n].

        `wrench` [N, 6] is F_ext at `frame`'s origin in that frame's axes (local); None means no contact.
        """
        q = as_joint_batch(q, self.dof)
        N = q.shape[0]
        qd = np.zeros_like(q) if qd is None else as_joint_batch(qd, self.dof, "qd")
        qdd = np.zeros_like(q) if qdd is None else as_joint_batch(qdd, self.dof, "qdd")
        if qd.shape[0] != N or qdd.shape[0] != N:
            raise ShapeError("qd/qdd", f"[{N}, {self.dof}]", qd.shape if qd.shape[0] != N else qdd.shape)
        g = as_vector_batch(gravity_base, N, 3, "gravity", STANDARD_GRAVITY)
        F = None if wrench is None else as_vector_batch(wrench, N, 6, "wrench")
        model, data = self.model, self.data
        out = np.empty_like(q)
        if F is None:
            for i in range(N):
                self._set_gravity(g[i])
                out[i] = pin.rnea(model, data, q[i], qd[i], qdd[i])
            return out
        fid = self.frame_id(frame)
        fr = model.frames[fid]
        joint, placement = fr.parentJoint, fr.placement
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        for i in range(N):
            self._set_gravity(g[i])
            # The wrench acts at the frame origin; pinocchio wants it in the parent joint's frame.
            fext[joint] = placement.act(pin.Force(F[i, :3], F[i, 3:]))
            out[i] = pin.rnea(model, data, q[i], qd[i], qdd[i], fext)
        return out

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) [N, n, n] (kg·m², kg), armature included."""
        q = as_joint_batch(q, self.dof)
        out = np.empty((q.shape[0], self.dof, self.dof))
        for i in range(q.shape[0]):
            M = pin.crba(self.model, self.data, q[i])
            out[i] = np.triu(M) + np.triu(M, 1).T
        return out

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
                         gravity_base: np.ndarray | None = None) -> np.ndarray:
        """Joint accelerations qdd = M^-1 (tau - C qd - g) (rad/s², m/s²), [N, n]."""
        q = as_joint_batch(q, self.dof)
        qd = as_joint_batch(qd, self.dof, "qd")
        tau = as_joint_batch(tau, self.dof, "tau")
        g = as_vector_batch(gravity_base, q.shape[0], 3, "gravity", STANDARD_GRAVITY)
        out = np.empty_like(q)
        for i in range(q.shape[0]):
            self._set_gravity(g[i])
            out[i] = pin.aba(self.model, self.data, q[i], qd[i], tau[i])
        return out

    def regressor(self, q: np.ndarray, qd: np.ndarray | None = None, qdd: np.ndarray | None = None,
                  gravity_base: np.ndarray | None = None) -> np.ndarray:
        """Joint-torque regressor Y [N, n, 10 n] with tau = Y(q, qd, qdd) · pi (Pinocchio's parameter order).

        pi stacks per link (m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz), inertia about the joint
        origin in the joint frame; `Robot.inertial_parameters()` gives the nominal pi. Armature is not included.
        """
        q = as_joint_batch(q, self.dof)
        N = q.shape[0]
        qd = np.zeros_like(q) if qd is None else as_joint_batch(qd, self.dof, "qd")
        qdd = np.zeros_like(q) if qdd is None else as_joint_batch(qdd, self.dof, "qdd")
        g = as_vector_batch(gravity_base, N, 3, "gravity", STANDARD_GRAVITY)
        out = np.empty((N, self.dof, 10 * (self.model.njoints - 1)))
        for i in range(N):
            self._set_gravity(g[i])
            out[i] = pin.computeJointTorqueRegressor(self.model, self.data, q[i], qd[i], qdd[i])
        return out

    def potential_energy(self, q: np.ndarray, gravity_base: np.ndarray | None = None) -> np.ndarray:
        """Gravitational potential energy of the links (J), [N]; its gradient in q is g(q)."""
        q = as_joint_batch(q, self.dof)
        g = as_vector_batch(gravity_base, q.shape[0], 3, "gravity", STANDARD_GRAVITY)
        out = np.empty(q.shape[0])
        for i in range(q.shape[0]):
            self._set_gravity(g[i])
            out[i] = pin.computePotentialEnergy(self.model, self.data, q[i])
        return out


def transform_wrench(wrench: np.ndarray, transform_a_to_b: np.ndarray) -> np.ndarray:
    """Express wrenches [N, 6] given at frame A's origin in A's axes at frame B's origin in B's axes.

    `transform_a_to_b` [N, 4, 4] or [4, 4] is the pose of A in B (^B T_A): f_B = R f_A, m_B = R m_A + p × f_B.
    """
    W = np.atleast_2d(np.asarray(wrench, dtype=float))
    T = np.asarray(transform_a_to_b, dtype=float)
    R, p = T[..., :3, :3], T[..., :3, 3]
    f = np.einsum("...ij,...j->...i", R, W[:, :3])
    m = np.einsum("...ij,...j->...i", R, W[:, 3:]) + np.cross(p, f)
    return np.concatenate([f, m], axis=1)
