"""Derived joint velocities/accelerations: noise against naive differences, stated vs measured error, step cost.

    python benchmarks/bench_derivatives.py [--samples 100000]

Writes the `derivatives` section of benchmarks/RESULTS.md: for 1 kHz positions of 7 joints (sums of sines up to
5.1 Hz, rounded to a 2^16-count encoder) the qdd error of the naive second difference, of the zero-phase
derivation and of the causal one (against the truth delayed by its stated delay), next to `expected_error`; the
time of `derive_offline` on the whole recording and of one `CausalDifferentiator.step` (target < 20 µs at 1 kHz).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FREQS = np.array([0.7, 2.3, 5.1])  # Hz
AMPS = np.array([0.5, 0.2, 0.05])  # rad
RATE_HZ = 1000.0
COUNTS = 2**16


def _results():
    spec = importlib.util.spec_from_file_location("bench_results", Path(__file__).parent / "results.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _motion(t: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = 2 * np.pi * FREQS
    arg = w * t[:, None, None] + phase[None]
    return np.sum(AMPS * np.sin(arg), axis=2), np.sum(-AMPS * w**2 * np.sin(arg), axis=2)


def _step_time_us(dof: int, repeats: int = 200, block: int = 1000) -> tuple[float, float]:
    """(best, median) over `repeats` blocks of the mean time of one step, µs."""
    from service.physics.derivatives import CausalDifferentiator

    diff = CausalDifferentiator(dof, RATE_HZ)
    q = np.cumsum(np.random.default_rng(0).normal(0, 1e-3, (repeats * block, dof)), axis=0)
    t = np.arange(repeats * block) / RATE_HZ
    per_block = []
    for r in range(repeats):
        start = time.perf_counter()
        for k in range(r * block, (r + 1) * block):
            diff.step(q[k], t[k])
        per_block.append((time.perf_counter() - start) / block * 1e6)
    return float(np.min(per_block)), float(np.median(per_block))


def hopper_lines() -> list[str]:
    """Real data: derived qd of the hopper test stand (1 kHz, hopping with foot impacts) vs the drives' qd."""
    from service.physics.derivatives import derive_offline

    folder = ROOT.parent / "shared" / "data" / "hopper_teststand"
    if not folder.is_dir():
        return ["(hopper test stand data not found: ../shared/data/hopper_teststand; real-data rows skipped)"]
    pos = np.loadtxt(folder / "dg_hopper_teststand-joint_positions.dat")
    vel = np.loadtxt(folder / "dg_hopper_teststand-joint_velocities.dat")
    n = min(len(pos), len(vel))
    pos, vel = pos[:n], vel[:n]
    assert np.array_equal(pos[:, 0], vel[:, 0]), "tick columns differ"
    t = (pos[:, 0] - pos[0, 0]) / RATE_HZ
    q, qd_drive = pos[:, 1:], vel[:, 1:]
    d2 = np.diff(q, 2, axis=0) * RATE_HZ**2
    naive_noise = 1.4826 * np.median(np.abs(np.diff(d2, 2, axis=0)), axis=0) / np.sqrt(6)
    out = [f"Hopper test stand (../shared/data/hopper_teststand, {n:,} ticks at 1 kHz, HFE/KFE, hopping): the "
           "naive second difference has a white-noise part of "
           f"{naive_noise[0]:.0f}/{naive_noise[1]:.0f} rad/s² (second differences, MAD) on top of the impacts. "
           "Derived qd against the drives' recorded qd:", "",
           "| cut-off | rms difference HFE / KFE (rad/s) | correlation | recorded qd std |", "|---|---|---|---|"]
    for cutoff in (None, 100.0):
        res = derive_offline(t, q, cutoff_hz=cutoff)
        assert res.qd is not None
        diff = np.sqrt(np.mean((res.qd - qd_drive) ** 2, axis=0))
        corr = [np.corrcoef(res.qd[:, j], qd_drive[:, j])[0, 1] for j in range(2)]
        out.append(f"| {res.info.cutoff_hz:g} Hz{' (default)' if cutoff is None else ''} | {diff[0]:.3f} / "
                   f"{diff[1]:.3f} | {corr[0]:.4f} / {corr[1]:.4f} | {qd_drive[:, 0].std():.2f} / "
                   f"{qd_drive[:, 1].std():.2f} |")
    return out


def main() -> None:
    from service.physics.derivatives import (
        derive_causal,
        derive_offline,
        expected_error,
        noise_gain,
        quantization_noise_std,
    )

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    t = np.arange(args.samples) / RATE_HZ
    phase = rng.uniform(0, 2 * np.pi, (7, 3))
    q_true, qdd_true = _motion(t, phase)
    step = 2 * np.pi / COUNTS
    q = np.round(q_true / step) * step
    sigma = quantization_noise_std(step)

    start = time.perf_counter()
    off = derive_offline(t, q)
    offline_s = time.perf_counter() - start
    causal = derive_causal(t, q)
    _, qdd_late = _motion(t - causal.info.delay_s, phase)

    def rms(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(x))))

    naive = np.diff(q, 2, axis=0) * RATE_HZ**2
    inner_off = (t > off.info.edge_s) & (t < t[-1] - off.info.edge_s)
    inner_causal = t > causal.info.edge_s
    rows = [
        ("naive second difference", rms(naive - qdd_true[1:-1]), sigma * np.sqrt(6) * RATE_HZ**2, "0"),
        (f"zero-phase, cut-off {off.info.cutoff_hz:g} Hz", rms((off.qdd - qdd_true)[inner_off]),
         expected_error(off.info, sigma, FREQS, AMPS).rms, "0"),
        (f"causal, cut-off {causal.info.cutoff_hz:g} Hz (vs delayed truth)",
         rms((causal.qdd - qdd_late)[inner_causal]), expected_error(causal.info, sigma, FREQS, AMPS).rms,
         f"{causal.info.delay_s * 1e3:.2f} ms"),
    ]
    lines = [
        f"7 joints, {args.samples:,} samples at {RATE_HZ:g} Hz: sums of sines at {', '.join(f'{f:g}' for f in FREQS)}"
        f" Hz ({', '.join(f'{a:g}' for a in AMPS)} rad), rounded to a {COUNTS}-count encoder (noise std "
        f"{sigma:.3g} rad). qdd error rms away from the ends, rad/s²:",
        "",
        "| method | measured | stated (`expected_error`) | delay |",
        "|---|---|---|---|",
        *(f"| {name} | {m:.4g} | {s:.4g} | {d} |" for name, m, s, d in rows),
        "",
        f"qdd noise gain (std per unit position noise std): naive {np.sqrt(6) * RATE_HZ**2:.3g} s^-2, zero-phase "
        f"{noise_gain(off.info):.3g}, causal {noise_gain(causal.info):.3g}: a naive 90-150 rad/s² becomes "
        f"{90 * noise_gain(off.info) / (np.sqrt(6) * RATE_HZ**2):.2f}-"
        f"{150 * noise_gain(off.info) / (np.sqrt(6) * RATE_HZ**2):.2f} rad/s² (zero-phase).",
        "",
        "| computation | time | target |",
        "|---|---|---|",
        f"| derive_offline, {args.samples:,} x 7 | {offline_s:.2f} s | |",
    ]
    for dof in (1, 7, 12):
        best, median = _step_time_us(dof)
        lines.append(f"| CausalDifferentiator.step, {dof} joints (best / median of 200 blocks) | {best:.1f} / "
                     f"{median:.1f} µs | < 20 µs |")
    lines += ["", *hopper_lines()]
    load = os.getloadavg()[0]
    lines += ["", f"Load average during the run: {load:.1f} on {os.cpu_count()} cores (a shared machine): the best "
                  "block is the cost of a step, the median includes waiting for a core."]
    body = "\n".join(lines)
    _results().write_section("derivatives", "Derived joint velocities and accelerations",
                             "python benchmarks/bench_derivatives.py", body)
    print(body)


if __name__ == "__main__":
    main()
