"""The sim-to-real diagnosis on real recordings with the vendors' models: Baxter's left arm and the hopper leg.

    python benchmarks/bench_diagnosis_real.py [--which baxter,hopper] [--json PATH] [--markdown PATH]

Baxter (../shared/data/baxter): the vendor's baxter.urdf as the nominal model (sidecar by `wrench robot init`: the
left arm's 7 joints, head_pan and the right arm locked at 0, flange left_hand), the 12 real trajectories read by
`service.datasets.baxter()` (q, qd, effort at about 100 Hz; qdd derived by the diagnosis). Split by trajectory:
the diagnosis fits 8 trajectories (with its own held-out blocks inside them) and the named effects, as fitted, are
re-simulated on the 4 it never saw (every third), whose shrink is the held-out number.

Hopper (../shared/data/hopper_teststand): teststand.urdf (sidecar: HFE, KFE, joint_z locked, flange contact),
imported by `wrench import table docs/examples/hopper/import.yaml`. It is one 3 s log: the first 70 % is
diagnosed, the last 30 % (a stretch of the motion the fit never saw) is the held-out part.

The vendor URDF of Baxter names some fixed joints as their child links (left_hand, ...); the robot builder's
joint locking refuses duplicated frame names, so the copy loaded here renames those fixed joints `<name>_joint`
(no inertial or kinematic value changes).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
WRENCH = str(Path(sys.executable).with_name("wrench"))


def _baxter_robot(tmp: Path):
    from service.robots import get_robot

    text = (DATA / "baxter" / "baxter.urdf").read_text()
    links = set(re.findall(r'<link name="([^"]+)"', text))
    for name in {j for j, kind in re.findall(r'<joint name="([^"]+)" type="([^"]+)"', text)
                 if kind == "fixed" and j in links}:
        text = text.replace(f'<joint name="{name}" type="fixed"', f'<joint name="{name}_joint" type="fixed"')
    urdf = tmp / "baxter.urdf"
    urdf.write_text(text)
    locks = [a for j in ("head_pan", *(f"right_{k}" for k in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")))
             for a in ("--lock", f"{j}=0")]
    joints = ",".join(f"left_{k}" for k in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))
    subprocess.run([WRENCH, "robot", "init", str(urdf), "--joints", joints, "--flange", "left_hand", *locks],
                   check=True, capture_output=True, text=True)
    return get_robot(str(urdf))


def _concat(robot, trajs, source: str):
    from service.recordings import Recording

    q = np.concatenate([t.q for t in trajs])
    qd = np.concatenate([t.qd for t in trajs])
    tau = np.concatenate([t.tau for t in trajs])
    ep = np.concatenate([np.full(len(t.q), k) for k, t in enumerate(trajs)])
    tt, off = [], 0.0
    for t in trajs:
        tt.append(off + np.arange(len(t.q)) / t.rate_hz)
        off = tt[-1][-1] + 1.0  # episodes apart in time
    return Recording.from_arrays(robot=robot, t=np.concatenate(tt), q=q, qd=qd, tau=tau, episode=ep, source=source)


def _summary(report, other: dict, fitted: list[str], held: list[str]) -> dict:
    d = report.data
    return {"robot": d["robot"], "fitted_on": fitted, "held_out": held, "verdict": d["verdict"],
            "effects": [{"name": e["name"], "spec": e["spec"],
                         "params": [{k: p[k] for k in ("key", "value", "ci95", "identified")} for p in e["params"]]}
                        for e in d["effects"]],
            "dropped": d["selection"]["dropped"], "shrink_in_fit_holdout": d["shrink"],
            "shrink_held_out_trajectories": other, "noise_floor": d["noise_floor"], "recording": d["recording"],
            "timing_s": d["timing_s"], "wrench": d["wrench"], "friction_shape": d.get("friction_shape", [])}


def baxter(out_dir: Path | None) -> dict:
    from service.datasets import baxter as load
    from service.diagnosis.api import diagnose, predict_other

    with tempfile.TemporaryDirectory() as tmp:
        robot = _baxter_robot(Path(tmp))
        trajs = load()
        held = [k for k in range(len(trajs)) if k % 3 == 2]
        fit = [k for k in range(len(trajs)) if k not in held]
        rec_fit = _concat(robot, [trajs[k] for k in fit], "Baxter left arm, 8 real trajectories")
        rec_held = _concat(robot, [trajs[k] for k in held], "Baxter left arm, 4 held-out real trajectories")
        t0 = time.perf_counter()
        report = diagnose(rec_fit, robot, seed=0)
        other = predict_other(report, rec_held, robot)
        if out_dir is not None:
            report.write(out_dir / "baxter")
        out = _summary(report, other, [trajs[k].name for k in fit], [trajs[k].name for k in held])
        out["seconds"] = time.perf_counter() - t0
        return out


def hopper(out_dir: Path | None) -> dict:
    from service.diagnosis.api import diagnose, predict_other
    from service.recordings import load_recording
    from service.robots import get_robot

    src = DATA / "hopper_teststand"
    with tempfile.TemporaryDirectory() as tmp:
        urdf = Path(tmp) / "teststand.urdf"
        urdf.write_text((src / "teststand.urdf").read_text())
        subprocess.run([WRENCH, "robot", "init", str(urdf), "--joints", "HFE,KFE", "--lock", "joint_z=0",
                        "--flange", "contact"], check=True, capture_output=True, text=True)
        rec_path = Path(tmp) / "hop.parquet"
        subprocess.run([WRENCH, "import", "table", str(ROOT / "docs/examples/hopper/import.yaml"), "--data-dir",
                        str(src), "--robot", str(urdf), "--out", str(rec_path)], check=True, capture_output=True,
                       text=True)
        robot = get_robot(str(urdf))
        rec = load_recording(rec_path, robot=robot)
        cut = int(0.7 * rec.n_samples)
        rec_fit, rec_held = rec.slice(np.arange(cut)), rec.slice(np.arange(cut, rec.n_samples))
        t0 = time.perf_counter()
        report = diagnose(rec_fit, robot, seed=0)
        other = predict_other(report, rec_held, robot)
        if out_dir is not None:
            report.write(out_dir / "hopper")
        out = _summary(report, other, [f"rows 0-{cut - 1}"], [f"rows {cut}-{rec.n_samples - 1}"])
        out["seconds"] = time.perf_counter() - t0
        return out


def markdown(results: dict[str, dict]) -> str:
    lines = ["Command: `.venv/bin/python benchmarks/bench_diagnosis_real.py`", ""]
    for name, r in results.items():
        lines += [f"**{name}** ({r['recording']['samples']:,} samples fitted, {r['recording']['rate_hz']:.0f} Hz, "
                  f"qdd {r['recording']['qdd']}; {r['seconds']:.0f} s): fitted on {', '.join(r['fitted_on'])}; "
                  f"held out: {', '.join(r['held_out'])}.", "",
                  f"Verdict: **{r['verdict']['status']}**: {r['verdict']['text']}.", ""]
        if r["effects"]:
            lines += ["| effect | identified parameters (95 % interval) | other parameters |", "|---|---|---|"]
            for e in r["effects"]:
                ident = "; ".join(f"{p['key']} = {p['value']:.4g} [{p['ci95'][0]:.4g}, {p['ci95'][1]:.4g}]"
                                  for p in e["params"] if p["identified"]) or "–"
                rest = ", ".join(p["key"] for p in e["params"] if not p["identified"]) or "–"
                lines.append(f"| {e['name']} | {ident} | {rest} |")
            lines.append("")
        s_in, s_out = r["shrink_in_fit_holdout"], r["shrink_held_out_trajectories"]
        unit = "/".join(sorted(set(s_out["unit"])))
        lines += ["| joint | gap RMS (held-out traj.) | after | shrink held-out traj. | shrink in-fit blocks | "
                  "noise floor |", "|---|---|---|---|---|---|"]
        nf = r["noise_floor"]["per_joint"] or [float("nan")] * len(s_out["before_rms"])
        for k in range(len(s_out["before_rms"])):
            lines.append(f"| j{k + 1} | {s_out['before_rms'][k]:.4g} {unit} | {s_out['after_rms'][k]:.4g} | "
                         f"{100 * s_out['shrink'][k]:.1f} % | {100 * s_in['shrink'][k]:.1f} % | {nf[k]:.3g} |")
        lines += [f"| all | {s_out['total_before_rms']:.4g} | {s_out['total_after_rms']:.4g} | "
                  f"{100 * s_out['total_shrink']:.1f} % | {100 * s_in['total_shrink']:.1f} % | |", ""]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--which", default="baxter,hopper")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--reports", type=Path, help="write each diagnosis report (HTML, JSON, PNGs) under this folder")
    a = ap.parse_args()
    if not DATA.is_dir():
        sys.exit(f"{DATA} is absent: the real recordings are needed")
    run = {"baxter": baxter, "hopper": hopper}
    which = [w.strip() for w in a.which.split(",") if w.strip()]
    bad = [w for w in which if w not in run]
    if bad:
        sys.exit(f"--which: unknown {', '.join(bad)}; choose from baxter, hopper")
    results = {w: run[w](a.reports) for w in which}
    md = markdown(results)
    print(md)
    if a.json:
        a.json.write_text(json.dumps(results, indent=1, default=float) + "\n")
    if a.markdown:
        a.markdown.write_text(md)


if __name__ == "__main__":
    main()
