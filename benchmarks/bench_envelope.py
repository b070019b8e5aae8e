"""Training-envelope check of the learned estimators: the intervals inside and outside, and the cost per sample.

The shipped iiwa7 static-dnn-1 on twin recordings with the realistic effects: unlevelled-base (the distribution it
was trained for) and random-wrench (random forces at 0-0.15 m plus random moments: the joint torques leave its
training range). Per set: samples outside the envelope, the channels most often out, the coverage of the calibrated
90 % intervals without and with the widening (`service.estimators.envelope`: sigma · (1 + 10 d)), and the median
factor. Then the cost of the per-channel check on one sample against the flag-only check it replaced.

Run: `python benchmarks/bench_envelope.py [--n-random 20000] [--no-write]`; results go to benchmarks/RESULTS.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from results import command_line, write_section

from service.bench.user_tests import channels_out
from service.bundles.load import load_bundle
from service.estimators.base import FLAG_OUT_OF_RANGE, JointInputs
from service.robots import get_robot
from service.sim.effects import parse_effects
from service.sim.scenarios import get_scenarios, no_progress

BUNDLE = Path(__file__).resolve().parents[1] / "models" / "iiwa7" / "static-dnn-1"


def _per_call_us(fn, n: int = 50_000) -> float:  # type: ignore[no-untyped-def]
    for _ in range(1000):
        fn()
    best = np.inf
    for _ in range(3):  # the fastest of three passes: the least disturbed by the other users of the cores
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n * 1e6)
    return float(best)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-unlevelled", type=int, default=400, help="poses per orientation of unlevelled-base")
    ap.add_argument("--n-random", type=int, default=20_000, help="random-wrench samples")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    est = load_bundle(BUNDLE).estimator
    robot = get_robot("iiwa7")
    sc = get_scenarios()
    sets = {"unlevelled-base": sc["unlevelled-base"].generate(robot, args.n_unlevelled, 11,
                                                              parse_effects("@realistic", robot), no_progress),
            "random-wrench": sc["random-wrench"].generate(robot, args.n_random, 12,
                                                          parse_effects("@realistic", robot), no_progress)}
    lines = ["iiwa7 static-dnn-1 (strict envelope: the bundle's valid_ranges of q, tau_delta, fap), twin recordings "
             "with `@realistic`; coverage of the 90 % intervals per axis f_x..m_z, min-max over the axes.", "",
             "| set | rows | outside | channels out (share of the outside rows) | coverage inside | "
             "coverage outside, calibrated | coverage outside, widened | median factor outside |",
             "|---|---|---|---|---|---|---|---|"]
    for name, rec in sets.items():
        rows = rec.extra["x_loaded"] == 1 if "x_loaded" in rec.extra else np.ones(rec.n_samples, dtype=bool)
        inputs = JointInputs.from_recording(rec.slice(rows), robot)
        out = est.estimate(inputs)
        calibrated = est.solver.observe(est.features(inputs)[3])[3]
        err = np.abs(out.wrench - np.asarray(rec.wrench)[rows])
        outside = (out.flags & FLAG_OUT_OF_RANGE) > 0

        def cover(sigma: np.ndarray, m: np.ndarray, err: np.ndarray = err) -> str:
            if not m.any():
                return "–"
            c = np.mean(err[m] <= sigma[m], axis=0)
            return f"{c.min():.2f}-{c.max():.2f}"

        channels, factor = "", "–"
        if outside.any():
            channels = channels_out(out.out_of_range[outside], out.input_channels)
            factor = f"{np.median(out.sigma[outside][:, 0] / calibrated[outside][:, 0]):.2f}"
        lines.append(f"| {name} | {int(rows.sum()):,} | {int(outside.sum()):,} | {channels} | "
                     f"{cover(out.sigma, ~outside)} | {cover(calibrated, outside)} | {cover(out.sigma, outside)} | "
                     f"{factor} |")
    # Cost of the check on one sample (the 17 range-checked columns of the eq. 25 feature row).
    env, cols = est.envelope, est._range_cols
    lo, hi = est._range_lo, est._range_hi
    X = np.zeros((1, est.spec.size))

    def flag_only() -> None:
        v = X[:, cols]
        ((v < lo) | (v > hi)).any(axis=1)

    def per_channel() -> None:
        env.check(X[:, cols])

    lines += ["", f"One sample, {env.size} channels: flag-only check (the previous code) {_per_call_us(flag_only):.2f} "
                  f"µs, per-channel mask + distance check {_per_call_us(per_channel):.2f} µs (fastest of 3 passes of "
                  "50,000 calls)."]
    body = "\n".join(lines)
    print(body)
    if not args.no_write:
        write_section("envelope", "Training envelope: per-channel check and widened intervals", command_line(), body)


if __name__ == "__main__":
    main()
