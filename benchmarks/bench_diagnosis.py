"""Sim-to-real gap diagnosis: the blind selftest table and the 100,000-sample 7-DoF timing.

    python benchmarks/bench_diagnosis.py [--cases 50] [--seed 0] [--skip-selftest] [--skip-timing]

Writes two sections of benchmarks/RESULTS.md: `diagnosis-selftest` (the table of `wrench diagnose selftest`) and
`diagnosis-speed` (a 100,000-sample excitation recording of the iiwa 7 with four effects and the sensor floor,
diagnosed end to end including report.json/html and the plots; target < 2 min on the 2-core machine).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _results():
    spec = importlib.util.spec_from_file_location("bench_results", Path(__file__).parent / "results.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


SPEED_EFFECTS = ("coulomb(j2=1.5,j4=0.6),viscous(all=0.4),sensor_gain(j4=1.04),time_shift(dt=0.002),"
                 "noise(j1=0.0067,j2=0.0067,j3=0.0044,j4=0.0044,j5=0.0044,j6=0.0017,j7=0.0017),"
                 "quantisation(datasheet=1)")


SHRINK_NOTE = (
    "Shrink of static cases with friction: a drive that stops keeps a random fraction of its friction level (the "
    "twin draws it uniformly per pose), and for the first pose of each group of the seed-000 static scenarios the "
    "approach direction is not in the recording (that pose was reached from one that is not recorded). Neither is "
    "in any recorded channel, so no model of the recorded data can predict that part of the gap: with the fraction "
    "alone the shrink at those joints is at most about 50 %. Those cases are scored on the identifiable part (the "
    "systematic gap minus the friction signature's part orthogonal to the approach columns, computed from the "
    "truth) and the raw shrink is given beside it, in the table's shrink column too; the diagnosis itself reports "
    "the settling fraction as not identifiable, with the remainder it expects. Parameters: only those the "
    "diagnosis marks identified (95 % interval within about ±10 %) are scored; the counts of the others are listed.")


def selftest(cases: int, seed: int, results) -> None:
    from service.diagnosis.selftest import run_selftest, table_markdown

    t0 = time.perf_counter()

    def progress(done: int, total: int, case) -> None:
        print(f"  case {done}/{total}: {case.robot} {case.scenario} hidden "
              f"{[h.name for h in case.hidden]} -> {case.found} ({case.seconds:.1f} s)", flush=True)

    result = run_selftest(cases, seed, progress=progress)
    elapsed = time.perf_counter() - t0
    body = (f"`wrench diagnose selftest --cases {cases} --seed {seed}` ({result['out_of_library_n']} out-of-library "
            f"gear-mesh ripple cases added), {elapsed / 60:.1f} min in all.\n\n" + table_markdown(result)
            + "\n\n" + SHRINK_NOTE)
    results.write_section("diagnosis-selftest", "Sim-to-real diagnosis: blind selftest",
                          f"wrench diagnose selftest --cases {cases} --seed {seed}", body)
    print(table_markdown(result).split("\n\n")[0])


def timing(results) -> None:
    from service.diagnosis.api import diagnose
    from service.robots import get_robot
    from service.sim.effects import parse_effects
    from service.sim.scenarios import get_scenarios, no_progress

    robot = get_robot("iiwa7")
    rec = get_scenarios()["excitation"].generate(robot, 10, 0, parse_effects(SPEED_EFFECTS, robot), no_progress)
    assert rec.n_samples == 100_000, rec.n_samples
    t0 = time.perf_counter()
    report = diagnose(rec, robot)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        report.write(tmp)
    t2 = time.perf_counter()
    total = t2 - t0
    stages = ", ".join(f"{k} {v:.1f} s" for k, v in report.data["timing_s"].items() if k != "total")
    body = "\n".join([
        f"Excitation recording of the iiwa 7 (7 DoF), {rec.n_samples:,} samples at 1 kHz, effects "
        f"`{SPEED_EFFECTS}`.",
        "",
        "| measure | value | target | met |",
        "|---|---|---|---|",
        f"| diagnosis (diagnose) | {t1 - t0:.1f} s | | |",
        f"| report.json + report.html + 6 PNGs | {t2 - t1:.1f} s | | |",
        f"| total | {total:.1f} s | < 120 s | {'yes' if total < 120 else 'no'} |",
        "",
        f"Stages: {stages}. Named: `{report.data['spec']}`; verdict {report.verdict}; held-out shrink "
        f"{100 * report.data['shrink']['total_shrink']:.1f} %.",
    ])
    results.write_section("diagnosis-speed", "Sim-to-real diagnosis: 100,000-sample 7-DoF recording",
                          "python benchmarks/bench_diagnosis.py --skip-selftest", body)
    print(body)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-selftest", action="store_true")
    ap.add_argument("--skip-timing", action="store_true")
    args = ap.parse_args()
    results = _results()
    if not args.skip_timing:
        timing(results)
    if not args.skip_selftest:
        selftest(args.cases, args.seed, results)


if __name__ == "__main__":
    main()
