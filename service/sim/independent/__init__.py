"""Independent generator of "real robot" recordings with hidden, partly unmodelled effects.

It shares nothing with the twin's effect library or engine: its own excitation (`nominal.excitation`), rigid
torque (`pinocchio.rnea` on the robot's model), effects (`effects`) and test cases with their truth (`cases`).
Used to test a sim-to-real gap diagnosis on effects it may or may not have in its vocabulary:

    from service.sim.independent import independent_cases, write_cases
    cases = independent_cases(("panda", "ur5", "iiwa7"), n=16, seed=0)
    write_cases("out/", n=16, seed=0)   # <case_id>.parquet + <case_id>.truth.json + index.json
"""

from service.sim.independent.cases import RECIPES, SIZE_BANDS, IndependentCase, independent_cases, write_cases
from service.sim.independent.nominal import Motion, NoiseSpec, excitation, simulate

__all__ = ["RECIPES", "SIZE_BANDS", "IndependentCase", "Motion", "NoiseSpec", "excitation", "independent_cases",
           "simulate", "write_cases"]
