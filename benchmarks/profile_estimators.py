"""Where one single-sample estimator step spends its time, for the shipped bundles (performance follow-up of issue 5).

    python benchmarks/profile_estimators.py [--bundles iiwa7/pfem-1,...] [--n 3000] [--top 12] [--no-profile]
    python benchmarks/profile_estimators.py --baseline DIR [--rounds 2] [--record]
    python benchmarks/profile_estimators.py --session --bundles iiwa7/pfem-1,iiwa7/static-dnn-2 [--baseline DIR]
    python benchmarks/profile_estimators.py --mlp --bundles iiwa7/static-dnn-2

For each bundle (default: iiwa7 pfem-1, dls-1, static-dnn-1 and heavy6 residual-1) it builds the estimator from
models/, feeds it 1-sample JointInputs the way the streaming layer does (already validated arrays, one session per
stream), and reports:
- the per-step time: least thread-CPU µs per step over repeats (the cost without preemptions) and the wall-clock
  median / p99 of single steps;
- batch throughput of `estimate` on 20,000 samples;
- a cProfile breakdown of the steps (cumulative time per function, the top `--top` entries), which names the
  Python-level costs (validation, SVD, einsum, Pinocchio calls, dataclass construction).
`--baseline DIR` compares with another copy of the code (e.g. `git archive` of the commit before a change, with
this script copied in): each round times the baseline, then this tree, in child processes, alternating, so both
see the same machine load; `--record` writes that comparison to RESULTS.md (section `estimator-step`).
`--session` times the whole per-sample path of a stream instead (`StreamSession.sample`: checks, estimate, contact
stage, answer checks and the answer dict), back-to-back and paced at 1 kHz, with a cProfile of it.
bench_service.py records the service figures.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import subprocess
import sys
import tempfile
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


def measure_bundle(path: Path, n: int) -> tuple[dict, object, list]:
    from service.bundles.load import load_bundle

    bundle = load_bundle(path)
    est, robot = bundle.estimator, bundle.robot
    inputs = one_sample_inputs(robot, n)
    step = est.session().step
    for x in inputs[:200]:  # warm-up (allocations, ONNX first runs)
        step(x)
    cpu = step_cpu_us(step, inputs)
    med, p99 = step_wall_us(step, inputs)
    batch = batch_inputs(robot, 20_000)
    est.estimate(batch.slice(slice(0, 500)))
    per_s = 0.0
    for _ in range(3):  # best of 3, on this thread's CPU time (preemptions by other jobs do not count)
        t = time.thread_time()
        est.estimate(batch)
        per_s = max(per_s, batch.n_samples / (time.thread_time() - t))
    info = {"kind": bundle.manifest.kind, "estimator": type(est).__name__, "cpu_us": cpu, "median_us": med,
            "p99_us": p99, "batch_per_s": per_s}
    return info, step, inputs


def stream_session(path: Path):
    """A StreamSession (service.api.session) on the bundle at `path`, hello channels q, qd, tau at 1 kHz."""
    from service.api.session import StreamSession
    from service.api.settings import Settings
    from service.api.state import ServiceState
    from service.bundles.registry import Registry

    state = ServiceState(Settings(preload=False), Registry(path.parent.parent, None))
    hello = {"type": "hello", "version": path.name, "rate_hz": 1000, "channels": ["q", "qd", "tau"]}
    return StreamSession(state, path.parent.name, hello, "bench")


def session_messages(robot, n: int, seed: int = 3) -> list[dict]:
    """n decoded sample frames (seq, t, q, qd, tau lists) as the WebSocket layer hands them to `sample`."""
    rng = np.random.default_rng(seed)
    q = robot.random_configurations(n, rng, margin=0.1)
    qd = rng.normal(scale=0.3, size=q.shape)
    tau = rng.normal(scale=2.0, size=q.shape)
    return [{"seq": i, "t": i * 1e-3, "q": q[i].tolist(), "qd": qd[i].tolist(), "tau": tau[i].tolist()}
            for i in range(n)]


def measure_session(path: Path, n: int, paced_n: int = 1000) -> dict:
    """`StreamSession.sample` per sample: back-to-back (least thread-CPU µs per call over 5 passes, wall median)
    and paced at 1 kHz (the wall time of each call, the loop sleeping to the next millisecond between calls)."""
    sess = stream_session(path)
    msgs = session_messages(sess.bundle.robot, n)
    for m in msgs[:300]:  # warm-up
        sess.sample(m, time.perf_counter())
    cpu = float("inf")
    for _ in range(5):
        t = time.thread_time()
        for m in msgs:
            sess.sample(m, 0.0)
        cpu = min(cpu, (time.thread_time() - t) / n * 1e6)
    wall = np.empty(n)
    for i, m in enumerate(msgs):
        t = time.perf_counter()
        sess.sample(m, t)
        wall[i] = time.perf_counter() - t
    paced = np.empty(paced_n)
    cpu_paced = 0.0
    next_t = time.perf_counter()
    for i in range(paced_n):
        next_t += 1e-3
        c, t = time.thread_time(), time.perf_counter()
        sess.sample(msgs[i % n], t)
        paced[i] = time.perf_counter() - t
        cpu_paced += time.thread_time() - c
        delay = next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    sess.close()
    return {"session_cpu_us": cpu, "session_median_us": float(np.median(wall)) * 1e6,
            "paced_median_us": float(np.median(paced)) * 1e6, "paced_p99_us": float(np.percentile(paced, 99)) * 1e6,
            "paced_cpu_us": cpu_paced / paced_n * 1e6}


def profile_bundle(path: Path, n: int, top: int, profile: bool) -> str:
    info, step, inputs = measure_bundle(path, n)
    lines = [f"## {path.parent.name}/{path.name} ({info['kind']}, {info['estimator']})",
             f"single-sample step: {info['cpu_us']:.1f} µs CPU (least over 5 passes of {n}); wall median "
             f"{info['median_us']:.1f} µs, p99 {info['p99_us']:.1f} µs; batch estimate of 20,000: "
             f"{info['batch_per_s']:,.0f} samples per CPU-second (best of 3)"]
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


def profile_session(path: Path, n: int, top: int) -> str:
    """cProfile of n `StreamSession.sample` calls, sorted by own time."""
    sess = stream_session(path)
    msgs = session_messages(sess.bundle.robot, n)
    for m in msgs[:300]:
        sess.sample(m, 0.0)
    prof = cProfile.Profile()
    prof.enable()
    for m in msgs:
        sess.sample(m, 0.0)
    prof.disable()
    sess.close()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    text = buf.getvalue()
    head = f"cProfile of {n} StreamSession.sample calls ({path.parent.name}/{path.name}):\n"
    return head + text[text.find("ncalls"):]


def mlp_compare(path: Path, n: int = 3000, paced_n: int = 500) -> str:
    """The bundle's ReLU MLP (Gemm + Relu layers) as plain float32 numpy mat-vecs against the ONNX Runtime call the
    estimator makes (I/O binding), on one feature row: back-to-back thread-CPU µs per call (least of 3 passes) and
    the wall median when paced at 1 kHz. Needs the `onnx` package (train extra) to read the weights."""
    import onnx
    from onnx import numpy_helper

    from service.bundles.load import load_bundle

    est = load_bundle(path).estimator
    est = getattr(est, "static", est)
    model = onnx.load(str(est.onnx_path))
    init = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    layers = []
    for node in model.graph.node:
        if node.op_type == "Gemm":
            attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
            w = init[node.input[1]]
            layers.append((np.ascontiguousarray(w if attrs.get("transB", 0) else w.T), init[node.input[2]]))
        elif node.op_type != "Relu":
            return f"{path}: not a plain Gemm/Relu MLP ({node.op_type})"

    def numpy_mlp(x: np.ndarray) -> np.ndarray:
        h = x[0]
        for k, (w, b) in enumerate(layers):
            h = w @ h
            h += b
            if k < len(layers) - 1:
                np.maximum(h, 0, out=h)
        return h

    x = np.random.default_rng(0).normal(size=(1, est.spec.size)).astype(np.float32)  # a normalised feature row
    buf, out, binding = est._bind(1)
    buf[:] = x

    def onnx_run() -> np.ndarray:
        est.ort.run_with_iobinding(binding)
        return out[0]

    rel = float(np.abs(numpy_mlp(x) - onnx_run()).max() / np.abs(onnx_run()).max())
    rows = []
    for name, fn in (("onnxruntime (I/O binding)", onnx_run), ("numpy float32 mat-vecs", lambda: numpy_mlp(x))):
        for _ in range(200):
            fn()
        cpu = float("inf")
        for _ in range(3):
            t = time.thread_time()
            for _ in range(n):
                fn()
            cpu = min(cpu, (time.thread_time() - t) / n * 1e6)
        lat = np.empty(paced_n)
        for i in range(paced_n):
            t = time.perf_counter()
            fn()
            lat[i] = time.perf_counter() - t
            time.sleep(1e-3)
        rows.append(f"{name}: back-to-back {cpu:.1f} µs CPU, paced 1 kHz median {np.median(lat) * 1e6:.1f} µs")
    return f"{path.parent.name}/{path.name} MLP, max |numpy - onnx| / max |onnx| = {rel:.1e}: " + "; ".join(rows)


def child_run(tree: Path, args: argparse.Namespace) -> dict:
    """This script's --json timings of the code in `tree` (a child process importing `service` from there)."""
    with tempfile.NamedTemporaryFile(suffix=".json") as tmp:
        cmd = [sys.executable, str(tree / "benchmarks" / "profile_estimators.py"), "--json", tmp.name, "--bundles",
               args.bundles, "--models", str(Path(args.models).resolve()), "--n", str(args.n),
               *(["--session"] if args.session else [])]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if res.returncode != 0:
            raise RuntimeError(f"timing {tree} failed: {res.stderr[-2000:]}")
        return json.loads(Path(tmp.name).read_text())


def compare(args: argparse.Namespace) -> str:
    """Alternating baseline / this-tree runs; a markdown table of the least CPU per step and the batch rate."""
    baseline = Path(args.baseline).resolve()
    runs: dict[str, list[dict]] = {"baseline": [], "this": []}
    loads = []
    for r in range(args.rounds):
        for label, tree in (("baseline", baseline), ("this", ROOT)):
            print(f"round {r + 1}/{args.rounds}: {label} ({tree}) ...", flush=True)
            loads.append(os.getloadavg()[0])
            out = child_run(tree, args)
            if not out["service"].startswith(str(tree)):
                raise RuntimeError(f"the child imported service from {out['service']}, not from {tree}")
            runs[label].append(out)
    loads.append(os.getloadavg()[0])
    if args.session:
        return _session_table(args, runs, loads)
    lines = [f"Single-sample step of each shipped bundle's estimator as a stream session calls it (1-sample "
             f"JointInputs, already validated), least thread-CPU µs per step over 5 passes of {args.n} poses, and "
             f"wall-clock median / p99 of single steps; batch: `estimate` on 20,000 samples, one core, samples per "
             f"second of thread-CPU time, best of 3. Baseline: "
             f"{args.baseline_label}; after: this tree. {args.rounds} rounds, baseline and after alternating (each "
             f"cell: the per-round values, best first). Load average (1 min) during the runs: "
             f"{min(loads):.1f} to {max(loads):.1f} on {os.cpu_count()} cores (other jobs shared the machine).",
             "",
             "| bundle | step CPU µs before | after | wall median µs before | after | wall p99 µs before | after "
             "| batch samples/CPU-s before | after |",
             "|---|---|---|---|---|---|---|---|---|"]

    def cells(label: str, name: str, key: str, best_low: bool = True, fmt: str = "{:.1f}") -> str:
        values = sorted((run["bundles"][name][key] for run in runs[label]), reverse=not best_low)
        return " / ".join(fmt.format(v) for v in values)

    for name in args.bundles.split(","):
        row = [name]
        for key, low, fmt in (("cpu_us", True, "{:.1f}"), ("median_us", True, "{:.1f}"), ("p99_us", True, "{:.0f}"),
                              ("batch_per_s", False, "{:,.0f}")):
            row += [cells("baseline", name, key, low, fmt), cells("this", name, key, low, fmt)]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _session_table(args: argparse.Namespace, runs: dict[str, list[dict]], loads: list[float]) -> str:
    lines = [f"`StreamSession.sample` per streamed sample (iiwa7, hello channels q, qd, tau; the answer dict with the "
             f"contact-model stage and the answer checks, no JSON encoding, no transport): back-to-back = least "
             f"thread-CPU µs per call over 5 passes of {args.n} samples and the wall median of single calls; paced = "
             f"1,000 calls at 1 kHz (the loop sleeps to the next millisecond), wall median / p99 of a call and its "
             f"mean thread-CPU µs. Baseline: {args.baseline_label}; after: this tree. {args.rounds} rounds, baseline "
             f"and after alternating in child processes (each cell: the per-round values, best first). Load average "
             f"(1 min) during the runs: {min(loads):.1f} to {max(loads):.1f} on {os.cpu_count()} cores.",
             "",
             "| bundle | back-to-back CPU µs before | after | wall median µs before | after | paced median µs before "
             "| after | paced p99 µs before | after | paced CPU µs before | after |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in args.bundles.split(","):
        row = [name]
        for key in ("session_cpu_us", "session_median_us", "paced_median_us", "paced_p99_us", "paced_cpu_us"):
            for label in ("baseline", "this"):
                values = sorted(run["bundles"][name][key] for run in runs[label])
                row.append(" / ".join(f"{v:.0f}" for v in values))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bundles", default=DEFAULT, help=f"robot/version list under models/ (default {DEFAULT})")
    parser.add_argument("--models", default=str(ROOT / "models"))
    parser.add_argument("--n", type=int, default=3000, help="single-sample steps per pass")
    parser.add_argument("--top", type=int, default=12)
    parser.add_argument("--no-profile", action="store_true", help="timings only")
    parser.add_argument("--json", default=None, help=argparse.SUPPRESS)  # child mode: timings to this file
    parser.add_argument("--baseline", default=None, help="another copy of the code to compare with")
    parser.add_argument("--baseline-label", default="the baseline tree",
                        help="what the baseline is, for the report (e.g. 'commit 0db52dd')")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--record", action="store_true", help="with --baseline: write RESULTS.md section")
    parser.add_argument("--mlp", action="store_true",
                        help="static-dnn bundles: the network as numpy mat-vecs against the ONNX Runtime call")
    parser.add_argument("--session", action="store_true",
                        help="time StreamSession.sample (the whole per-sample path of a stream), back-to-back and "
                             "paced at 1 kHz, instead of the estimator step")
    args = parser.parse_args()
    if args.json:
        import service

        out = {"service": str(Path(service.__file__).resolve().parent), "bundles": {}}
        for name in args.bundles.split(","):
            if args.session:
                out["bundles"][name] = measure_session(Path(args.models) / name, args.n)
            else:
                out["bundles"][name] = measure_bundle(Path(args.models) / name, args.n)[0]
        Path(args.json).write_text(json.dumps(out))
        return
    if args.baseline:
        body = compare(args)
        print(body)
        if args.record and args.session:
            parser.error("--record rewrites the estimator-step table; paste the --session table by hand")
        if args.record:
            sys.path.insert(0, str(ROOT / "benchmarks"))
            from results import command_line, write_section

            write_section("estimator-step", "Estimator single-sample step and batch rate, before / after",
                          command_line(), body)
        return
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} on {os.cpu_count()} cores", flush=True)
    if args.mlp:
        for name in args.bundles.split(","):
            print(mlp_compare(Path(args.models) / name), flush=True)
        return
    if args.session:
        for name in args.bundles.split(","):
            print(name, {k: round(v, 1) for k, v in measure_session(Path(args.models) / name, args.n).items()})
            if not args.no_profile:
                print(profile_session(Path(args.models) / name, args.n, args.top), flush=True)
        return
    for name in args.bundles.split(","):
        print(profile_bundle(Path(args.models) / name, args.n, args.top, not args.no_profile), flush=True)
        print(flush=True)
    print(f"load average {os.getloadavg()[0]:.2f} at the end", flush=True)


if __name__ == "__main__":
    main()
