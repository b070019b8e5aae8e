"""The tendon-driven continuum segment (seed 004): tendon displacements and tensions at 50 Hz -> 2-D tip force.

The controller's message is what the segment's drive measures: the four tendon displacements (m; x+, x-, y+,
y-) and the four tendon tensions (N, load cells). The adapter streams them (channels `tendon_pos`,
`tendon_tension`) to the robot's `sequence` model, whose window of the last samples the service keeps per
session, and answers the tip force (f_x, f_y) in the force sensor's axes.

A service that has no continuum model, or whose stream does not take tendon channels, cannot estimate
anything for this robot: every answer is then invalid with the service's reason (checked again every 5 s, so a
model activated later is picked up), never a zero force.

Safe behaviour: fresh up to 40 ms (two cycles), held and marked stale up to 100 ms, then invalid (tip force None,
contact unknown, on_invalid="report"). Answers flagged warming_up (the session's window is not yet full: its
missing past is padded with the first sample) are not used: like seed 004, the estimator is active once a whole
window (50 samples, 1 s) has been sent. Contact / collision levels: 0.2 / 1.5 N on f_x, f_y.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from clients.adapters.base import Adapter, AdapterOutput, ContactThresholds, SafePolicy

Vec = tuple[float, ...]


@dataclass(frozen=True)
class TendonState:
    """One 50 Hz cycle: time (s), tendon displacements (m) and tensions (N), tendons x+, x-, y+, y-."""

    t: float
    displacement: Vec
    tension: Vec


@dataclass(frozen=True)
class ContinuumOutput(AdapterOutput):
    @property
    def tip_force(self) -> tuple[float, float] | None:
        """(f_x, f_y) in N, None when invalid."""
        return None if self.wrench is None else (self.wrench.fx, self.wrench.fy)


class ContinuumAdapter(Adapter[TendonState, ContinuumOutput]):
    robot_id = "continuum"
    rate_hz = 50.0
    default_policy = SafePolicy(fresh_s=0.040, hold_s=0.100, on_invalid="report",
                                distrust=frozenset({"warming_up"}))
    default_thresholds = ContactThresholds((0.2, 0.2, math.inf, math.inf, math.inf, math.inf),
                                           (1.5, 1.5, math.inf, math.inf, math.inf, math.inf))
    channels = ("tendon_pos", "tendon_tension")
    required = ("tendon_pos", "tendon_tension")
    output_type = ContinuumOutput

    def to_sample(self, state: TendonState) -> dict[str, Any]:
        return {"t": float(state.t), "tendon_pos": [float(x) for x in state.displacement],
                "tendon_tension": [float(x) for x in state.tension]}

    @classmethod
    def states_from_recording(cls, rec: Any, rows: Sequence[int] | None = None) -> list[TendonState]:
        idx = np.arange(rec.n_samples) if rows is None else np.asarray(rows)
        if rec.tendon_pos is None or rec.tendon_tension is None:
            raise ValueError("continuum: the recording has no tendon channels")
        d, f, t = rec.tendon_pos[idx].tolist(), rec.tendon_tension[idx].tolist(), rec.t[idx].tolist()
        return [TendonState(t[i], tuple(d[i]), tuple(f[i])) for i in range(len(idx))]
