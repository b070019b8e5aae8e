"""What the diagnosis tests share: the iiwa7 sensor floor and a short excitation recording of the twin."""

from __future__ import annotations

from service.recordings import Recording
from service.sim.effects import parse_effects
from service.sim.scenarios.moving import excitation

NOISE = "noise(j1=0.006,j2=0.006,j3=0.004,j4=0.004,j5=0.004,j6=0.002,j7=0.002)"


def excitation_recording(robot, spec: str, seed: int = 3, **kw) -> Recording:
    """Two periods of the excitation trajectory at 250 Hz with the effects `spec`."""
    return excitation(robot, 2, seed, parse_effects(spec, robot), rate_hz=250.0, **kw)
