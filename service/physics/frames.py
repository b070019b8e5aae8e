"""A wrench given in another frame, expressed at the flange origin in flange axes (forward kinematics)."""

from __future__ import annotations

import numpy as np

from service.physics.core import Physics


def wrench_to_flange(physics: Physics, frame: str, q: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """The wrench [N, 6] = (f, m) in N, N·m given in `frame`, at the flange origin in flange axes.

    Poses from `Physics.frame_pose` at each row's q [N, n] (base frame).
    - `flange`: unchanged.
    - `base` (and a world frame whose axes are the base's): a wrench at the flange origin in base axes; only the
      rotation R_BF (flange axes in base coordinates) applies: f_F = R_BF^T f_B, m_F = R_BF^T m_B.
    - `tool` or another frame X of the model: a wrench at X's origin in X's axes. With ^F T_X = (R, p) the pose
      of X in the flange frame, the force rotates and its moment is carried to the flange origin:
      f_F = R f_X, m_F = R m_X + p x f_F. For X on the end effector's body it is the same wrench: the joint
      torques agree, J_X^T w_X = J_F^T w_F (local Jacobians).
    """
    if frame == "flange":
        return wrench
    force, moment = wrench[:, :3], wrench[:, 3:]
    flange_in_base = physics.frame_pose(q, "flange")
    rot_bf = flange_in_base[:, :3, :3]
    if frame == "base":
        return np.concatenate([np.einsum("nji,nj->ni", rot_bf, force), np.einsum("nji,nj->ni", rot_bf, moment)],
                              axis=1)
    frame_in_base = physics.frame_pose(q, frame)
    # ^F T_X = (^B T_F)^-1 ^B T_X: R = R_BF^T R_BX, p = R_BF^T (p_BX - p_BF)
    rot = np.einsum("nji,njk->nik", rot_bf, frame_in_base[:, :3, :3])
    offset = np.einsum("nji,nj->ni", rot_bf, frame_in_base[:, :3, 3] - flange_in_base[:, :3, 3])
    force_f = np.einsum("nij,nj->ni", rot, force)
    moment_f = np.einsum("nij,nj->ni", rot, moment) + np.cross(offset, force_f)
    return np.concatenate([force_f, moment_f], axis=1)
