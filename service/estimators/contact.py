"""Contact models: what the joints' external torque is explained by, and which of its components the joints see.

Every joint-torque estimator ends in the same balance: the external joint torque tau_ext (N·m, N for a prismatic
joint) is caused by the contact through the transpose of the contact Jacobian,

    tau_ext = J_c(q)^T F_c,

and the contact model says what F_c is and where it acts:

- `wrench` [6]: force and moment (N, N·m) at a point (the flange or the tool point, plus an offset);
  J_c = the point's 6 x n Jacobian. Needs 6 independent joint directions to be determined.
- `force` [3]: a point force (N) at a tool point, no moment unknowns: J_c = the linear rows (3 x n) of that
  point's Jacobian. A pushed tool tip, a foot on the ground.
- `force_on_link` [3]: the same at a point on a named link (a forearm collision).
- `joint_torque` [n]: tau_ext itself (N·m), always available.

The components are expressed in the axes of `flange`, `tool`, `base` or `world` (the point stays where the model
puts it; only the axes change: f_A = R_A^T f_world).

Solve, in physical units. For `wrench` the moment unknowns are scaled by a length L (m, the robot's reach), so that
every column of A = J_c^T has the unit of a lever arm (m): tau_ext = J_v^T f + (L J_w^T)(m / L). With the SVD
A = P diag(s) Q^T (s in m), the least-squares answer is x = Q diag(g) P^T tau_ext with g_i = 1 / s_i, and
1 / s_i is the noise gain of direction Q_i: newtons of force error per N·m of torque noise. Then:
- s_i <= rank tolerance: the joints cannot see direction Q_i at all. A component a is answered only when it has
  no part along these directions (|Q_null^T e_a| ~ 0); otherwise it is null with the reason - never a
  minimum-norm guess.
- s_i < 1 / max_noise_gain (m): the direction is weak (near singular, flagged); only there may a damped
  solve g_i = s_i / (s_i² + lambda²) (lambda in m) bound the error, at the price of a bias. A pose where the
  joints see fewer directions than at a generic pose (`generic_rank`) is at a singularity and flagged too; a
  direction unseen at every pose (a planar leg's sideways force) is the model's structure and is not.
The noise gain of component a is |row a of the solve operator| (N per N·m; N·m per N·m for a moment).
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from service.errors import WrenchError
from service.estimators import kernels
from service.estimators.linalg import svd_full, svd_full_pair

CONTACT_MODELS = ("wrench", "force", "force_on_link", "joint_torque")
CONTACT_AXES = ("flange", "tool", "base", "world")
WRENCH_COMPONENTS = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")
FORCE_COMPONENTS = ("f_x", "f_y", "f_z")

#: Default largest noise gain (N of force error per N·m of joint-torque noise) of a well-conditioned direction:
#: 50 N per N·m is a 2 cm lever arm. Above it a direction is flagged near-singular (and damped where asked).
DEFAULT_MAX_NOISE_GAIN = 50.0
#: Singular values (m) below this fraction of the largest are directions the joints do not see at all.
RANK_TOLERANCE = 1e-9
#: A component is answered when its squared projection on the unseen directions is below this.
_OBSERVABLE_TOLERANCE = 1e-9


class ContactModelError(WrenchError):
    """A contact model that does not fit the robot or the request."""

    def __init__(self, what: str, problem: str):
        self.what = what
        self.problem = problem
        super().__init__(f"contact {what}: {problem}")


class FlangeSVD:
    """One sample's flange Jacobian in flange axes with its moment rows scaled by L, and that matrix's SVD.

    A = (D J)^T [n, 6], D = diag(1, 1, 1, L, L, L) (L = `length_m`, m): every column of A is a lever arm (m).
    A = P diag(s) Q^T (P [n, n], s [k] descending, Qt = Q^T [6, 6], k = min(n, 6)). The single-sample estimators
    compute it once per sample, next to their own SVD of J (`with_scaled`): their near-singular test reads s, and
    the contact stage of a wrench at the flange in flange axes (the estimators' native output) solves with it
    instead of a second Jacobian and SVD.
    """

    __slots__ = ("length_m", "P", "s", "Qt", "s_list")

    def __init__(self, length_m: float, P: np.ndarray, s: np.ndarray, Qt: np.ndarray):
        self.length_m = length_m
        self.P, self.s, self.Qt = P, s, Qt
        self.s_list: list[float] = s.tolist()

    @staticmethod
    def with_scaled(J: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, FlangeSVD]:
        """(U [1, 6, 6], s [1, k], V^T [1, n, n]) of J [1, 6, n] and the FlangeSVD of A = (D J)^T.

        The first three are what `linalg.svd_full(J)` returns (the same gufunc on the same matrix: the same
        numbers). A is factored as A, not as its transpose, as the contact stage always did: LAPACK's signs of the
        singular vectors (the answers' weakest direction) differ between a matrix and its transpose.
        """
        A = np.empty((1, J.shape[2], 6))
        A[0] = J[0].T
        A[0, :, 3:] *= length_m
        (U, s, Vt), (P, sA, Qt) = svd_full_pair(J, A)
        return U, s, Vt, FlangeSVD(length_m, P[0], sA[0], Qt[0])

    def rank(self) -> int:
        """How many directions the joints see: s_i above the rank tolerance (the rule of `near_singular`)."""
        sl = self.s_list
        tol = max(RANK_TOLERANCE * sl[0], 1e-12) if sl else 0.0
        return sum(1 for v in sl if v > tol)

    def near_singular(self, max_noise_gain: float, full_rank: int) -> bool:
        """`jacobian.near_singular` of this sample, on these singular values.

        True when a seen direction's noise gain 1 / s_i exceeds max_noise_gain (N per N·m), or the joints see
        fewer directions than `full_rank`.
        """
        rank = self.rank()
        weak_m = 1.0 / max_noise_gain
        return rank < full_rank or any(v < weak_m for v in self.s_list[:rank])


@dataclass(frozen=True)
class ContactSpec:
    """Which contact the external joint torque is explained by, and in which axes the answer is given.

    model: wrench | force | force_on_link | joint_torque. point: `flange` or `tool` (wrench, force) or a link
    name (force_on_link). offset_m: the contact point in the `point` frame's axes, from its origin (m).
    axes: flange | tool | base | world (the axes of the answer's components).
    """

    model: str = "wrench"
    point: str = "flange"
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axes: str = "flange"

    def __post_init__(self) -> None:
        if self.model not in CONTACT_MODELS:
            raise ContactModelError("model", f"{self.model!r} is not one of {', '.join(CONTACT_MODELS)}")
        if self.axes not in CONTACT_AXES:
            raise ContactModelError("axes", f"{self.axes!r} is not one of {', '.join(CONTACT_AXES)}")
        if self.model in ("wrench", "force") and self.point not in ("flange", "tool"):
            raise ContactModelError("point", f"{self.point!r}: a {self.model} acts at the flange or the tool point "
                                             "(use model force_on_link for a point on another link)")
        off = tuple(float(v) for v in self.offset_m)
        if len(off) != 3 or not all(np.isfinite(off)):
            raise ContactModelError("offset_m", "expected 3 finite numbers (m, in the point frame)")
        object.__setattr__(self, "offset_m", off)

    @staticmethod
    def default_for(robot: Any) -> ContactSpec:
        """The robot's default: a 6-D wrench at the flange when it has 6 joints or more, else a tool-point force.

        With fewer than 6 joints a wrench is never determined; a point force is, in the directions the joints
        see (the others are answered as null).
        """
        if robot.dof >= 6:
            return ContactSpec()
        return ContactSpec(model="force", point="tool", axes="base")

    @staticmethod
    def parse(value: Any, default: ContactSpec, what: str = "contact") -> ContactSpec:
        """A spec from the wire: a model name, or an object with model/point/offset_m/axes over `default`.

        Changing the model without naming a point takes that model's usual point (flange for a wrench, tool for
        a force).
        """
        if value is None:
            return default
        if isinstance(value, str):
            value = {"model": value}
        if not isinstance(value, Mapping):
            raise ContactModelError(what, "expected a model name or an object with model, point, offset_m, axes")
        unknown = set(value) - {"model", "point", "offset_m", "axes"}
        if unknown:
            raise ContactModelError(f"{what}.{sorted(unknown)[0]}", "unknown field; known: model, point, offset_m, "
                                                                    "axes")
        for key in ("model", "point", "axes"):
            if key in value and not isinstance(value[key], str):
                raise ContactModelError(f"{what}.{key}", "expected a string")
        model = value.get("model", default.model)
        if "point" in value:
            point = value["point"]
        elif model == default.model:
            point = default.point
        else:
            point = "flange" if model == "wrench" else "tool"
        if model == "force_on_link" and "point" not in value:
            raise ContactModelError(f"{what}.point", "force_on_link needs the link name in 'point'")
        offset = value.get("offset_m", default.offset_m if model == default.model else (0.0, 0.0, 0.0))
        if (not isinstance(offset, list | tuple) or len(offset) != 3
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in offset)):
            raise ContactModelError(f"{what}.offset_m", "expected 3 numbers (m, in the point frame)")
        return ContactSpec(model=model, point=point, offset_m=tuple(offset), axes=value.get("axes", default.axes))

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "point": self.point, "offset_m": list(self.offset_m), "axes": self.axes}

    @functools.cached_property
    def quantity(self) -> str:
        return {"wrench": "wrench", "joint_torque": "tau_ext"}.get(self.model, "force")

    @functools.cached_property
    def field_name(self) -> str:
        """The answer's field: the quantity and its axes (wrench_flange, force_base, tau_ext); once per spec."""
        return "tau_ext" if self.model == "joint_torque" else f"{self.quantity}_{self.axes}"


@dataclass(frozen=True)
class ContactAnswer:
    """The contact estimate of a batch, one row per sample.

    values [N, m]: the components (N, N·m; joint units for joint_torque), NaN where the joints cannot observe
    them; observable [N, m] bool; rank [N]: how many independent combinations the joints see; noise_gain [N, m]:
    error per unit of joint-torque noise for each component (N per N·m; NaN where unobservable); weakest [N, m]:
    the unit direction (moments divided by `length_m` for a wrench) with the largest noise gain that is still
    answered; weakest_gain [N] its gain (N per N·m); near_singular [N] bool: a direction's gain is above the limit.
    sigma [N, m] | None: the estimator's calibrated half-widths when the answer is its native output.
    """

    spec: ContactSpec
    components: tuple[str, ...]
    values: np.ndarray
    observable: np.ndarray
    rank: np.ndarray
    noise_gain: np.ndarray
    weakest: np.ndarray
    weakest_gain: np.ndarray
    near_singular: np.ndarray
    length_m: float = 1.0
    sigma: np.ndarray | None = None
    reasons: tuple[str, ...] = field(default=())

    @property
    def n_samples(self) -> int:
        return int(self.values.shape[0])

    def unobservable_reasons(self, i: int) -> dict[str, str]:
        """Component -> why sample i has no value for it (empty when every component is answered)."""
        missing = [c for c, ok in zip(self.components, self.observable[i], strict=True) if not ok]
        if not missing:
            return {}
        m = len(self.components)
        r = int(self.rank[i])
        why = (f"the joint torques do not determine it at this pose: the joints see {r} independent combination"
               f"{'s' if r != 1 else ''} of the {m} {self.spec.model} components")
        return dict.fromkeys(missing, why)

    def observability(self, i: int) -> dict[str, Any]:
        """The wire form of sample i's observability report."""
        weakest_gain = float(self.weakest_gain[i])
        return {
            "rank": int(self.rank[i]), "unknowns": len(self.components),
            "noise_gain": [v if v == v else None for v in self.noise_gain[i].tolist()],  # NaN -> null
            "weakest_direction": self.weakest[i].tolist(),
            "weakest_noise_gain": weakest_gain if math.isfinite(weakest_gain) else None,
            "unobservable": ({} if int(self.rank[i]) >= len(self.components) or self.observable[i].all()
                             else self.unobservable_reasons(i)),
        }

    def row_values(self, i: int) -> list[float | None]:
        return [v if v == v else None for v in self.values[i].tolist()]  # NaN (unobservable) -> null


class ContactSolver:
    """The contact-model solve of J_c^T F_c = tau_ext for one robot and one ContactSpec (see the module docstring).

    Built once per (robot, spec): it keeps its own Pinocchio model copy with the contact point as a frame, so a
    call per sample is one Jacobian, one frame placement and one small SVD.
    """

    def __init__(self, robot: Any, spec: ContactSpec, *, max_noise_gain: float = DEFAULT_MAX_NOISE_GAIN,
                 damping_m: float = 0.0, length_m: float | None = None, compiled: bool = True):
        """`compiled`: a sample's arithmetic after its SVD in `kernels.contact_one` where numba is available."""
        if not max_noise_gain > 0:
            raise ContactModelError("max_noise_gain", "must be a positive number of N per N·m")
        self.robot = robot
        self.spec = spec
        self.dof = int(robot.dof)
        self.max_noise_gain = float(max_noise_gain)
        self.weak_m = 1.0 / self.max_noise_gain
        self.damping2 = float(damping_m) ** 2
        self.length_m = float(length_m) if length_m is not None else characteristic_length(robot)
        self.model = robot.model.copy()
        self._local = threading.local()
        self.point_id = self._add_point_frame()
        axes_frame = {"flange": "flange", "tool": "tool"}.get(spec.axes)
        self.axes_id = None if axes_frame is None else self.model.getFrameId(axes_frame)
        base = getattr(getattr(robot, "description", None), "base", None)
        self.R_world_base = (pin.rpy.rpyToMatrix(*base.rpy) if base is not None and spec.axes == "base"
                             else np.eye(3))
        self.generic_rank = self.dof if spec.model == "joint_torque" else generic_rank(self._scaled_jacobian, robot)
        if spec.model == "joint_torque":
            self.components: tuple[str, ...] = tuple(f"tau_{k}" for k in range(1, self.dof + 1))
        elif spec.model == "wrench":
            self.components = WRENCH_COMPONENTS
        else:
            self.components = FORCE_COMPONENTS
        #: The estimate frame whose own output this spec asks for (a wrench at its origin in its axes), else None.
        self.native_frame = (spec.point if spec.model == "wrench" and spec.point == spec.axes
                             and spec.offset_m == (0.0, 0.0, 0.0) else None)
        m = len(self.components)
        self._all_observable = np.ones((1, m), dtype=bool)
        self._all_observable.flags.writeable = False
        self._kernels = kernels.get() if compiled else None

    @property
    def data(self) -> pin.Data:
        """The calling thread's Pinocchio data (scratch space: threads must not share it)."""
        data = getattr(self._local, "data", None)
        if data is None:
            data = self._local.data = self.model.createData()
        return data

    def _add_point_frame(self) -> int:
        spec, model = self.spec, self.model
        if spec.model == "joint_torque":
            return -1
        parent_name = spec.point
        if not model.existFrame(parent_name):
            links = sorted({f.name for f in model.frames if f.type == pin.FrameType.BODY})
            raise ContactModelError("point", f"{parent_name!r} is not a link of robot {self.robot.id} (links: "
                                             f"{', '.join(links[:12])}{', ...' if len(links) > 12 else ''})")
        parent = model.frames[model.getFrameId(parent_name)]
        placement = parent.placement * pin.SE3(np.eye(3), np.asarray(spec.offset_m, dtype=float))
        return model.addFrame(pin.Frame("contact_point", parent.parentJoint, placement, pin.FrameType.OP_FRAME))

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J_c [N, m, n]: the contact point's Jacobian rows in the answer's axes (m/s per unit qd; rad/s for w)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        N = q.shape[0]
        model, data, fid = self.model, self.data, self.point_id
        rows = 6 if self.spec.model == "wrench" else 3
        out = np.empty((N, rows, self.dof))
        ref = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        for i in range(N):
            J = pin.computeFrameJacobian(model, data, q[i], fid, ref)  # origin at the point, world axes
            if self.axes_id is not None:
                R = pin.updateFramePlacement(model, data, self.axes_id).rotation
            else:
                R = self.R_world_base
            Rt = R.T
            out[i, :3] = Rt @ J[:3]
            if rows == 6:
                out[i, 3:] = Rt @ J[3:]
        return out

    def _scaled_jacobian(self, q: np.ndarray) -> np.ndarray:
        J = self.jacobian(q)
        if J.shape[1] == 6:
            J[:, 3:] *= self.length_m
        return J

    def solve(self, q: np.ndarray, tau_ext: np.ndarray) -> ContactAnswer:
        """The contact components for tau_ext [N, n] (N·m) at poses q [N, n]."""
        tau_ext = np.atleast_2d(np.asarray(tau_ext, dtype=float))
        N = tau_ext.shape[0]
        if self.spec.model == "joint_torque":
            ones = np.ones((N, self.dof), dtype=bool)
            return ContactAnswer(self.spec, self.components, tau_ext.copy(), ones, np.full(N, self.dof),
                                 np.ones((N, self.dof)), np.zeros((N, self.dof)), np.ones(N),
                                 np.zeros(N, dtype=bool), 1.0)
        if N == 1:
            return self._solve_one(np.asarray(q, dtype=float).reshape(-1), tau_ext[0])
        Jc = self.jacobian(q)
        m = Jc.shape[1]
        A = np.swapaxes(Jc, 1, 2).copy()  # [N, n, m] = J_c^T
        scale = np.ones(m)
        if m == 6:
            scale[3:] = self.length_m
            A[:, :, 3:] *= self.length_m
        P, s, Qt = np.linalg.svd(A, full_matrices=True)  # A = P diag(s) Q^T; s [N, k], k = min(n, m)
        k = s.shape[1]
        s_max = np.maximum(s[:, :1], 1e-300)
        seen = s > np.maximum(RANK_TOLERANCE * s_max, 1e-12)
        rank = seen.sum(axis=1)
        weak = seen & (s < self.weak_m)
        safe = np.where(seen, s, 1.0)
        gain = np.where(seen, 1.0 / safe, 0.0)
        if self.damping2 > 0:
            gain = np.where(weak, s / (s**2 + self.damping2), gain)
        Q = np.swapaxes(Qt, 1, 2)  # [N, m, m], columns = directions in the (scaled) unknowns
        proj = np.einsum("nik,ni->nk", P[:, :, :k], tau_ext)  # P^T tau_ext
        x = np.einsum("nmk,nk->nm", Q[:, :, :k], gain * proj) * scale
        # Unseen directions: the unseen singular directions and, with fewer joints than unknowns, the rest of Q.
        unseen = np.concatenate([~seen, np.ones((N, m - k), dtype=bool)], axis=1)
        leak = np.einsum("nmj,nj->nm", Q**2, unseen.astype(float))
        observable = leak < _OBSERVABLE_TOLERANCE
        noise = np.sqrt(np.einsum("nmk,nk->nm", Q[:, :, :k] ** 2, gain**2)) * scale
        values = np.where(observable, x, np.nan)
        noise = np.where(observable, noise, np.nan)
        last = np.maximum(rank - 1, 0)
        weakest = Q[np.arange(N), :, last]
        weakest_gain = np.where(rank > 0, 1.0 / safe[np.arange(N), last], np.inf)
        singular = weak.any(axis=1) | (rank < self.generic_rank)
        return ContactAnswer(self.spec, self.components, values, observable, rank, noise, weakest, weakest_gain,
                             singular, self.length_m)

    def _solve_one(self, q: np.ndarray, tau_ext: np.ndarray) -> ContactAnswer:
        """`solve` for one sample: the same formula on 2-D arrays (no batched einsum), the streaming hot path."""
        model, data = self.model, self.data
        J = pin.computeFrameJacobian(model, data, q, self.point_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        if self.axes_id is not None:
            Rt = pin.updateFramePlacement(model, data, self.axes_id).rotation.T
        else:
            Rt = self.R_world_base.T
        m = len(self.components)
        Jc = np.empty((m, self.dof))
        Jc[:3] = Rt @ J[:3]
        if m == 6:
            Jc[3:] = (Rt @ J[3:]) * self.length_m
        P, s, Qt = svd_full(Jc.T[None].copy())  # A = J_c^T = P diag(s) Q^T
        return self._from_svd(P[0], s[0], Qt[0], s[0].tolist(), tau_ext, True)

    def _from_svd(self, P: np.ndarray, s: np.ndarray, Qt: np.ndarray, sl: list[float], tau_ext: np.ndarray,
                  values: bool) -> ContactAnswer:
        """The one-sample answer from the SVD of the scaled A = J_c^T = P diag(s) Q^T (s also as a list, `sl`).

        values=False leaves the components out when every one is observable (the caller passes an estimate's own
        numbers through); they are still computed where some component is not.
        """
        m = len(self.components)
        L = self.length_m
        kern = self._kernels
        if kern is not None:
            xs = np.empty(m)
            noise = np.empty(m)
            observable = np.empty(m, dtype=bool)
            rank, weak_any, full, weakest_gain = kern.contact_one(P, s, Qt, kernels.writable(tau_ext), L, self.weak_m,
                                                                  self.damping2, values, xs, noise, observable)
            last = max(rank - 1, 0)
            return _contact_answer(self.spec, self.components, xs[None] if values or not full else None,
                                   self._all_observable if full else observable[None], np.array([rank]),
                                   noise[None], Qt[last][None], np.array([weakest_gain]),
                                   np.array([weak_any or rank < self.generic_rank]), L, None)
        k = len(sl)
        tol = max(RANK_TOLERANCE * sl[0], 1e-12) if k else 0.0
        rank = sum(1 for v in sl if v > tol)  # s descending: the seen directions come first
        gains = [1.0 / v for v in sl[:rank]] + [0.0] * (k - rank)
        weak_m = self.weak_m
        weak = [i for i in range(rank) if sl[i] < weak_m]
        if self.damping2 > 0 and weak:
            for i in weak:
                v = sl[i]
                gains[i] = v / (v * v + self.damping2)
        gain = np.array(gains)
        Q = Qt.T
        Qk = Q if k == m else Q[:, :k]
        noise = np.sqrt((Qk**2) @ gain**2)
        if rank >= m:
            observable = self._all_observable[0]
            full = True
        else:
            observable = (Q[:, rank:] ** 2).sum(axis=1) < _OBSERVABLE_TOLERANCE
            full = bool(observable.all())
        x: np.ndarray | None = None
        if values or not full:
            x = Qk @ (gain * (P[:, :k].T @ tau_ext))
            if m == 6:
                x[3:] *= L
        if m == 6:
            noise[3:] *= L
        if not full:
            assert x is not None
            x[~observable] = np.nan
            noise[~observable] = np.nan
        last = max(rank - 1, 0)
        weakest_gain = 1.0 / sl[last] if rank > 0 else math.inf
        singular = bool(weak) or rank < self.generic_rank
        return _contact_answer(self.spec, self.components, None if x is None else x[None],
                               self._all_observable if full else observable[None], np.array([rank]), noise[None],
                               Q[:, last][None], np.array([weakest_gain]), np.array([singular]), L, None)

    def _native_one(self, est: Any, fsvd: FlangeSVD) -> ContactAnswer | None:
        """`answer` for one sample of an estimate in this spec's own frame, from the estimate's `FlangeSVD`.

        The same formula as `_solve_one` on the estimator's Jacobian J (LOCAL flange axes: the same matrix as the
        contact point's world-aligned Jacobian turned into flange axes, up to rounding) and its one SVD.
        None when the SVD was taken with another length L (the caller solves afresh).
        """
        if fsvd.length_m != self.length_m:
            return None
        out = self._from_svd(fsvd.P, fsvd.s, fsvd.Qt, fsvd.s_list, est.tau_ext[0], False)
        if out.values is None:  # every component observable: the estimate's own numbers
            out.__dict__.update(values=np.asarray(est.wrench, dtype=float), sigma=est.sigma)
            return out
        # not fully observable (rank < 6): the solve's components, null where unobservable, and no sigma
        out.__dict__.update(sigma=None if est.sigma is None else np.full(est.sigma.shape, np.nan))
        return out

    def answer(self, est: Any, q: np.ndarray) -> ContactAnswer:
        """The contact answer of an estimate: from its tau_ext, or from its wrench through its own frame's J^T.

        When the spec is the estimate's own output (a wrench at its frame, in its axes) and the joints see all
        six components, the estimate's numbers (and calibrated sigma) are passed through unchanged. A one-sample
        estimate that carries its `FlangeSVD` (the single-sample estimators' fast path) is answered from it.
        """
        tau_ext = getattr(est, "tau_ext", None)
        native = self.native_frame is not None and self.native_frame == est.frame
        if native and tau_ext is not None and est.frame == "flange":
            fsvd = getattr(est, "flange_svd", None)
            if fsvd is not None:
                fast = self._native_one(est, fsvd)
                if fast is not None:
                    return fast
        if tau_ext is None:
            if est.frame not in ("flange", "tool"):
                raise ContactModelError("model", f"an estimate in frame {est.frame!r} has no joint-torque form")
            J = _local_jacobian(self.model, self.data, q, est.frame)
            tau_ext = np.einsum("nij,ni->nj", J, est.wrench)
        out = self.solve(q, tau_ext)
        if not native:
            return out
        # Row by row (a sample answers the same alone or in a batch): where the joints see all six components,
        # the estimate itself; elsewhere the solve, null where unobservable.
        full = out.observable.all(axis=1)
        if full.all():
            return ContactAnswer(out.spec, out.components, np.asarray(est.wrench, dtype=float), out.observable,
                                 out.rank, out.noise_gain, out.weakest, out.weakest_gain, out.near_singular,
                                 out.length_m, est.sigma)
        values = np.where(full[:, None], est.wrench, out.values)
        sigma = None if est.sigma is None else np.where(full[:, None], est.sigma, np.nan)
        return ContactAnswer(out.spec, out.components, values, out.observable, out.rank, out.noise_gain,
                             out.weakest, out.weakest_gain, out.near_singular, out.length_m, sigma)


def _contact_answer(spec: ContactSpec, components: tuple[str, ...], values: Any, observable: np.ndarray,
                    rank: np.ndarray, noise_gain: np.ndarray, weakest: np.ndarray, weakest_gain: np.ndarray,
                    near_singular: np.ndarray, length_m: float, sigma: np.ndarray | None) -> ContactAnswer:
    """A ContactAnswer built without the frozen dataclass's per-field __init__ (the per-sample hot path)."""
    out = object.__new__(ContactAnswer)
    out.__dict__.update(spec=spec, components=components, values=values, observable=observable, rank=rank,
                        noise_gain=noise_gain, weakest=weakest, weakest_gain=weakest_gain,
                        near_singular=near_singular, length_m=length_m, sigma=sigma, reasons=())
    return out


def _local_jacobian(model: pin.Model, data: pin.Data, q: np.ndarray, frame: str) -> np.ndarray:
    q = np.atleast_2d(q)
    fid = model.getFrameId(frame)
    out = np.empty((q.shape[0], 6, model.nv))
    for i in range(q.shape[0]):
        out[i] = pin.computeFrameJacobian(model, data, q[i], fid, pin.ReferenceFrame.LOCAL)
    return out


def generic_rank(solver_jacobian: Any, robot: Any, n_poses: int = 16, seed: int = 0) -> int:
    """The rank J_c^T has at a generic pose: the most independent directions over random poses within the limits.

    Fewer at a pose means a configuration singularity (flagged); the same everywhere is the contact model's
    structure (a planar leg never sees a sideways force), answered as unobservable but not flagged.
    """
    rng = np.random.default_rng(seed)
    lo = np.maximum(np.asarray(robot.model.lowerPositionLimit, dtype=float), -np.pi)
    hi = np.minimum(np.asarray(robot.model.upperPositionLimit, dtype=float), np.pi)
    q = rng.uniform(lo, hi, size=(n_poses, robot.dof))
    J = solver_jacobian(q)
    s = np.linalg.svd(J, compute_uv=False)
    return int((s > np.maximum(RANK_TOLERANCE * s[:, :1], 1e-12)).sum(axis=1).max())


def flange_rank(robot: Any) -> int:
    """The generic rank of the flange's 6 x n Jacobian (6 for an arm with 6 joints or more, less for a planar one)."""
    return ContactSolver(robot, ContactSpec()).generic_rank


def characteristic_length(robot: Any) -> float:
    """L (m) that puts moments on the scale of forces (a moment of L·1 N counts like 1 N).

    The distance from the first joint to the tool point at the neutral pose, at least 0.1 m.
    """
    model = robot.model
    data = model.createData()
    q0 = pin.neutral(model)
    pin.framesForwardKinematics(model, data, q0)
    tool = data.oMf[model.getFrameId("tool")].translation
    first = data.oMi[1].translation if model.njoints > 1 else np.zeros(3)
    return max(float(np.linalg.norm(tool - first)), 0.1)


class ContactStage:
    """One solver per contact spec of one robot, built on first use (the API keeps one per bundle)."""

    def __init__(self, robot: Any, default: ContactSpec | None = None, *,
                 max_noise_gain: float = DEFAULT_MAX_NOISE_GAIN, damping_m: float = 0.0):
        self.robot = robot
        self.default = default or ContactSpec.default_for(robot)
        self.max_noise_gain = max_noise_gain
        self.damping_m = damping_m
        self._solvers: dict[ContactSpec, ContactSolver] = {}

    def solver(self, spec: ContactSpec | None = None) -> ContactSolver:
        spec = spec or self.default
        solver = self._solvers.get(spec)
        if solver is None:
            if len(self._solvers) >= 64:  # specs come from requests: keep the cache bounded
                self._solvers.clear()
            solver = self._solvers[spec] = ContactSolver(self.robot, spec, max_noise_gain=self.max_noise_gain,
                                                         damping_m=self.damping_m)
        return solver

    def answer(self, est: Any, q: np.ndarray, spec: ContactSpec | None = None) -> ContactAnswer:
        return self.solver(spec).answer(est, q)
