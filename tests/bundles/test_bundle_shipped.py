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
#: robots without a learned bundle serve PFEM.
LEARNED_DEFAULTS = {"iiwa7": ("static-dnn-2", "static-dnn"), "heavy6": ("residual-1", "residual"),
                    "lwr4": ("tool-gravity-1", "tool-gravity")}


@pytest.mark.parametrize("robot", ROBOTS)
def test_shipped_default_is_the_robots_best_model(shipped, robot):
    assert robot in shipped.robots()
    version, kind = LEARNED_DEFAULTS.get(robot, ("pfem-1", "jacobian"))
    assert (EMBEDDED_ROOT / robot / "ACTIVE").read_text().strip() == version
    bundle = shipped.get(robot)
    assert (bundle.version, bundle.manifest.kind) == (version, kind)
