"""Where one single-sample estimator step spends its time, for the shipped bundles (performance follow-up of issue 5).

    python benchmarks/profile_estimators.py [--bundles iiwa7/pfem-1,...] [--n 3000] [--top 12] [--no-profile]

For each bundle (default: iiwa7 pfem-1, dls-1, static-dnn-1 and heavy6 residual-1) it builds the estimator from
models/, feeds it 1-sample JointInputs the way the streaming layer does (already validated arrays, one session per
stream), and reports:
- the per-step time: least thread-CPU µs per step over repeats (the cost without preemptions) and the wall-clock
  median / p99 of single steps;
- batch throughput of `estimate` on 20,000 samples;
- a cProfile breakdown of the steps (cumulative time per function, the top `--top` entries), which names the
  Python-level costs (validation, SVD, einsum, Pinocchio calls, dataclass construction).
Numbers go to stdout only; bench_service.py records the service figures in RESULTS.md.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT = "iiwa7/pfem-1,iiwa7/dls-1,iiwa7/static-dnn-1,heavy6/residual-1"


def one_sample_inputs(robot, n: int, seed: int = 3) -> list:
    """n 1-sample JointInputs (q, qd, tau or cur, gravity), built like the streaming layer's (validated arrays)."""
    from service.estimators.base import JointInputs

    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.1)
    qd = rng.normal(scale=0.3, size=q.shape)
    tau = rng.normal(scale=2.0, size=q.shape)
    g = np.array([[0.0, 0.0, -9.80665]])
    out = []
    for i in range(n):
        fields = {"q": q[i:i + 1], "qd": qd[i:i + 1], "gravity": g}
        if robot.sensing_mode == "motor_current":
            fields["cur"] = tau[i:i + 1] / np.maximum(np.abs(robot.sensing.current_to_torque), 1e-9)
        else:
            fields["tau"] = tau[i:i + 1]
        out.append(JointInputs(**fields))
    return out


def batch_inputs(robot, n: int, seed: int = 11):
    from service.estimators.base import JointInputs

    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.1)
    qd = rng.normal(scale=0.3, size=q.shape)
    tau = rng.normal(scale=2.0, size=q.shape)
    if robot.sensing_mode == "motor_current":
        return JointInputs.build(robot, q, qd=qd, cur=tau / np.maximum(np.abs(robot.sensing.current_to_torque), 1e-9))
    return JointInputs.build(robot, q, qd=qd, tau=tau)


def step_cpu_us(step, inputs: list, repeats: int = 5) -> float:
    """Least thread-CPU µs per step over `repeats` passes over `inputs`."""
    best = float("inf")
    for _ in range(repeats):
        t = time.thread_time()
        for x in inputs:
            step(x)
        best = min(best, (time.thread_time() - t) / len(inputs) * 1e6)
    return best


def step_wall_us(step, inputs: list) -> tuple[float, float]:
    lat = np.empty(len(inputs))
    for i, x in enumerate(inputs):
        t = time.perf_counter()
        step(x)
        lat[i] = time.perf_counter() - t
    lat *= 1e6
    return float(np.median(lat)), float(np.percentile(lat, 99))


def profile_bundle(path: Path, n: int, top: int, profile: bool) -> str:
    from service.bundles.load import load_bundle

    bundle = load_bundle(path)
    est, robot = bundle.estimator, bundle.robot
    inputs = one_sample_inputs(robot, n)
    session = est.session()
    step = session.step
    for x in inputs[:200]:  # warm-up (allocations, ONNX first runs)
        step(x)
    cpu = step_cpu_us(step, inputs)
    med, p99 = step_wall_us(step, inputs)
    batch = batch_inputs(robot, 20_000)
    est.estimate(batch.slice(slice(0, 500)))
    t = time.perf_counter()
    est.estimate(batch)
    per_s = batch.n_samples / (time.perf_counter() - t)
    lines = [f"## {path.parent.name}/{path.name} ({bundle.manifest.kind}, {type(est).__name__})",
             f"single-sample step: {cpu:.1f} µs CPU (least over 5 passes of {n}); wall median {med:.1f} µs, "
             f"p99 {p99:.1f} µs; batch estimate of 20,000: {per_s:,.0f} samples/s"]
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        for x in inputs:
            step(x)
        prof.disable()
        buf = io.StringIO()
        stats = pstats.Stats(prof, stream=buf)
        stats.sort_stats("tottime").print_stats(top)
        text = buf.getvalue()
        body = text[text.find("ncalls"):] if "ncalls" in text else text
        lines += [f"cProfile, {n} steps, sorted by own time (profiler overhead inflates the totals):", body.rstrip()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundles", default=DEFAULT, help=f"robot/version list under models/ (default {DEFAULT})")
    parser.add_argument("--models", default=str(ROOT / "models"))
    parser.add_argument("--n", type=int, default=3000, help="single-sample steps per pass")
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--no-profile", action="store_true", help="timings only")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} on {os.cpu_count()} cores", flush=True)
    for name in args.bundles.split(","):
        print(profile_bundle(Path(args.models) / name, args.n, args.top, not args.no_profile), flush=True)
        print(flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} at the end", flush=True)


if __name__ == "__main__":
    main()
