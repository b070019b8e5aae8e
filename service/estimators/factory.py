"""Build a runtime estimator from a verified bundle manifest (one builder per estimator kind).

Each estimator module exposes `from_manifest(robot, manifest, bundle_dir) -> Estimator`; this table maps the
manifest's `kind` to it. A static kind whose settings say `"dynamics": "nominal"` is served inertia-compensated
(`motion.InertiaCompensated`: the nominal M qdd + C qd taken out of the measured torque first).
Imports are lazy so that serving one kind never loads another's dependencies.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from service.bundles.manifest import Manifest
from service.errors import WrenchError
from service.estimators.base import Estimator
from service.robots.robot import Robot

BUILDERS: dict[str, str] = {
    "jacobian": "service.estimators.jacobian",
    "static-dnn": "service.estimators.static_dnn",
    "residual": "service.estimators.residual",
    "sequence": "service.estimators.sequence",
    "tool-gravity": "service.estimators.tool_gravity",
}


class UnsupportedEstimator(WrenchError):
    def __init__(self, kind: str):
        super().__init__(f"estimator kind {kind!r} has no runtime builder in this version; known: "
                         f"{', '.join(sorted(BUILDERS))}")


def estimator_from_manifest(robot: Robot, manifest: Manifest, bundle_dir: Path) -> Estimator:
    module = BUILDERS.get(manifest.kind)
    if module is None:
        raise UnsupportedEstimator(manifest.kind)
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            raise UnsupportedEstimator(manifest.kind) from exc
        raise
    estimator = mod.from_manifest(robot, manifest, bundle_dir)
    if manifest.settings.get("dynamics", "static") != "static":  # a static model served on a moving robot
        from service.estimators.motion import wrap_if_configured

        return wrap_if_configured(estimator, manifest.settings)
    return estimator
