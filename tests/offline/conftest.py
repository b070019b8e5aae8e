"""Fixtures of the offline estimate/eval tests: the 3-joint user arm, a registry with its bundles, recordings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from offline_testlib import FORCE_POINT_M, URDF

from service.bundles.create import create_bundle
from service.physics.core import Physics
from service.recordings import Recording, save_recording
from service.robots import get_robot


@pytest.fixture(scope="session")
def arm3():
    return get_robot(URDF)


@pytest.fixture(scope="session")
def point_force_recording(arm3, tmp_path_factory) -> Path:
    """Static poses pushed by a pure force at FORCE_POINT_M: tau = g(q) - J_flange^T (f, r × f) (ideal sensors).

    The recorded ground truth is that force as the wrench at the flange in flange axes: f = R^T f_world and the
    moment r × f about the flange origin.
    """
    rng = np.random.default_rng(3)
    n = 300
    q = arm3.random_configurations(n, rng, margin=0.1)
    phys = Physics(arm3)
    f_world = rng.normal(scale=10.0, size=(n, 3))
    R = phys.frame_pose(q, "flange")[:, :3, :3]
    f_flange = np.einsum("nji,nj->ni", R, f_world)
    wrench = np.concatenate([f_flange, np.cross(np.asarray(FORCE_POINT_M), f_flange)], axis=1)
    g = np.tile([0.0, 0.0, -9.80665], (n, 1))
    tau = phys.gravity_torque(q, g) - phys.external_torque(q, wrench, "flange")
    # static poses: qd = qdd = 0 recorded (nothing to derive from unrelated poses)
    rec = Recording.from_arrays(robot=str(URDF), t=np.arange(n) * 0.01, q=q, qd=np.zeros_like(q),
                                qdd=np.zeros_like(q), tau=tau,
                                gravity=g, wrench=wrench, source="test: pure point force, static poses")
    path = tmp_path_factory.mktemp("rec") / "point_force.parquet"
    save_recording(rec, path)
    return path


@pytest.fixture(scope="session")
def excitation_recording(arm3, tmp_path_factory) -> Path:
    """Two 10 s free-motion episodes with contact episodes of the twin (no effects), at 1 kHz."""
    from service.sim.scenarios import get_scenarios, no_progress

    rec = get_scenarios()["excitation"].generate(arm3, 2, 0, [], no_progress)
    path = tmp_path_factory.mktemp("rec") / "excitation.parquet"
    save_recording(rec, path)
    return path


@pytest.fixture(scope="session")
def registry(tmp_path_factory, excitation_recording) -> Path:
    root = tmp_path_factory.mktemp("models")
    create_bundle(URDF, "pfem", root)
    create_bundle(URDF, "identified", root, recording=excitation_recording)
    return root
