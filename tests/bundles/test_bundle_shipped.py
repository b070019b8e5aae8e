"""The bundles shipped in models/: one PFEM and one DLS bundle per robot, verified, calibrated, PFEM active."""

import pytest

from service.bundles.load import read_manifest, verify_bundle
from service.bundles.registry import EMBEDDED_ROOT, Registry
from service.robots import list_robot_ids

ROBOTS = list_robot_ids()


@pytest.fixture(scope="module")
def shipped() -> Registry:
    return Registry(EMBEDDED_ROOT)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("version, damping", [("pfem-1", 0.0), ("dls-1", 0.05)])
def test_shipped_bundle_verifies(robot, version, damping):
    path = EMBEDDED_ROOT / robot / version
    failed = [f"{c.name}: {c.detail}" for c in verify_bundle(path) if not c.ok]
    assert not failed, f"{path} fails ({failed}); regenerate with python -m service.bundles.ship"
    m, _ = read_manifest(path)
    assert m.kind == "jacobian" and m.settings["damping"] == damping and m.intervals is not None
    assert m.provenance.command.startswith("python -m service.bundles.ship")
    cov = m.benchmarks["coverage_test"]["coverage"]
    assert len(cov) == 6 and all(0.85 <= c <= 0.95 for c in cov), cov
    assert sum(p.stat().st_size for p in path.iterdir()) < 16_000


#: The default model of a robot is its best shipped estimator on the realistic twin (models/README.md says why);
#: robots used moving without a learned bundle serve DLS inertia-compensated (dls-2), the others PFEM.
LEARNED_DEFAULTS = {"iiwa7": ("static-dnn-2", "static-dnn"), "heavy6": ("residual-1", "residual"),
                    "lwr4": ("tool-gravity-1", "tool-gravity"), "iiwa14": ("dls-2", "jacobian"),
                    "panda": ("dls-2", "jacobian"), "ur5": ("dls-2", "jacobian"), "psm": ("dls-2", "jacobian")}


@pytest.mark.parametrize("robot, version", [("iiwa7", "static-dnn-2"), ("iiwa14", "dls-2"), ("panda", "dls-2"),
                                            ("ur5", "dls-2"), ("psm", "dls-2")])
def test_shipped_compensated_bundles_are_their_static_base_served_moving(robot, version):
    m, _ = read_manifest(EMBEDDED_ROOT / robot / version)
    base, _ = read_manifest(EMBEDDED_ROOT / robot / m.settings["static_base"])
    assert m.settings["dynamics"] == "nominal" and m.kind == base.kind
    assert m.provenance.command.startswith("python -m service.bundles.compensated")
    assert [n.sha256 for n in m.networks] == [n.sha256 for n in base.networks]
    friction = m.settings["friction"]
    assert len(friction["fc"]) == len(friction["fv"]) == len(m.robot.joint_names)
    assert all(fc >= 0 for fc in friction["fc"])  # Coulomb friction opposes motion


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_default_is_the_robots_best_model(shipped, robot):
    assert robot in shipped.robots()
    version, kind = LEARNED_DEFAULTS.get(robot, ("pfem-1", "jacobian"))
    assert (EMBEDDED_ROOT / robot / "ACTIVE").read_text().strip() == version
    bundle = shipped.get(robot)
    assert (bundle.version, bundle.manifest.kind) == (version, kind)
