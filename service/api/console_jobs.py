"""The console's background work: twin sessions, diagnoses and evaluations, each in its own worker process.

Nothing here runs on the event loop or in the service's process beyond bookkeeping: a worker is a spawned
process (its numpy and Pinocchio work never holds the service's GIL) that reports through a multiprocessing
queue; one drain thread per job copies those reports into the job's state, which the console's routes read.

- A twin job runs the `wrench demo` loop (clients.sim.SimulatedController replaying the robot's digital-twin
  scenario through the robot's adapter, at the robot's rate) against the service itself over a WebSocket, and
  reports every k-th cycle (k = rate / plot_hz: the page sees a readable rate, the session runs at full rate):
  the estimate and the twin's true wrench (N, N·m, in the session's frame), sigma, flags, observability per
  axis (false where the service answered null: the joints cannot observe that component), round trip (µs),
  and the running counts (skipped by the service's deadline, stale or invalid for the controller, dropped).
- A diagnose job runs service.diagnosis.api.diagnose on an uploaded recording and writes its report directory
  (report.html, PNGs); progress is the diagnosis's own (stage, fraction done).
- An eval job scores a model on an uploaded recording with its ground-truth wrench (service.offline.score) and
  writes the estimate-vs-recorded plot.
"""

from __future__ import annotations

import atexit
import itertools
import math
import multiprocessing as mp
import queue as queue_mod
import shutil
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.errors import WrenchError

#: Cycles per second the page is sent of a twin session (the session itself runs at the robot's rate).
PLOT_HZ = 25.0
#: Samples of a twin session kept for the page (at PLOT_HZ: the last 40 s).
KEEP_SAMPLES = 1000
MAX_TWIN_S = 300.0
AXES = ("f_x", "f_y", "f_z", "m_x", "m_y", "m_z")


class ConsoleBusy(WrenchError):
    http_status = 429

    def __init__(self, what: str, limit: int):
        super().__init__(f"{limit} {what} already running on this service; wait for one to finish or stop one")


class UnknownJob(WrenchError):
    http_status = 404

    def __init__(self, job_id: str):
        super().__init__(f"no console job {job_id!r} on this service (jobs end with the service's process)")


class JobFileMissing(WrenchError):
    http_status = 404

    def __init__(self, name: str):
        super().__init__(f"the job wrote no file {name!r}; open its report.html")


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _six(w: Any) -> list[float | None]:
    return [None] * 6 if w is None else [_finite(v) for v in w.as_tuple()]


# --- worker processes (run in a spawned interpreter: arguments and reports are plain data) ----------------------
def twin_worker(robot: str, url: str, duration_s: float, plot_hz: float, reports: Any, stop: Any) -> None:
    """The `wrench demo` control loop against `url`, reporting decimated cycles to `reports`."""
    try:
        from clients.adapters import get_adapter
        from clients.sim import SimulatedController, contact_start, payload_of, twin_recording

        reports.put({"type": "stage", "text": f"digital twin: generating {robot}'s scenario"})
        rec = twin_recording(robot)
        cls = get_adapter(robot)
        adapter = cls(url, framing="msgpack", transport="ws", payload=payload_of(rec))  # type: ignore[arg-type]
        ctl = SimulatedController(adapter, rec, start_s=contact_start(rec))
        reports.put({"type": "stage", "text": "opening the session"})
        info = adapter.start(wait_s=10.0)
        scenario = rec.scenario.get("name") if isinstance(rec.scenario, dict) else rec.scenario
        reports.put({"type": "session", "robot": robot, "rate_hz": adapter.rate, "plot_hz": plot_hz,
                     "scenario": str(scenario), "problem": adapter.problem or "",
                     "session_id": info.session_id if info else None, "version": info.version if info else "",
                     "kind": info.kind if info else "", "frame": info.frame if info else "",
                     "contact": (info.raw.get("contact") if info else None)})
        every = max(1, int(round(adapter.rate / plot_hz)))
        counts = {"fresh": 0, "stale": 0, "invalid": 0, "skipped": 0, "dropped": 0, "cycles": 0}
        flag_counts: dict[str, int] = {}
        last_seq: list[int | None] = [None]

        def on_tick(k: int, row: int, out: Any) -> None:
            counts["cycles"] = k + 1
            counts[out.status] += 1
            est = getattr(adapter, "_latest", None)  # the answer behind `out`: the service's skipped/dropped
            if est is not None and est.seq != last_seq[0]:
                last_seq[0] = est.seq
                counts["skipped"] += int(est.skipped)
                counts["dropped"] = int(est.dropped)
                for f in est.flags:
                    flag_counts[f] = flag_counts.get(f, 0) + 1
            if k % every:
                return
            wrench = _six(out.wrench)
            # from the service's last answer, not the controller's verdict: an answer judged too old still says
            # which components the joints observe (null there); None before the first answer
            observable = None if est is None else [math.isfinite(v) for v in est.wrench.as_tuple()]
            truth = [_finite(float(v)) for v in ctl.truth[row]]
            server_age = getattr(est, "age_s", None) if est is not None else None
            reports.put({"type": "sample", "t": k / adapter.rate, "wrench": wrench, "truth": truth,
                         "sigma": _six(out.sigma), "flags": sorted(out.flags), "status": out.status,
                         "contact": out.contact, "observable": observable,
                         "latency_us": _finite(out.latency_s * 1e6), "age_us": _finite(out.age_s * 1e6),
                         "server_age_us": None if server_age is None else _finite(server_age * 1e6),
                         "frame": out.frame, "version": out.version, "counts": dict(counts),
                         "flag_counts": dict(flag_counts), "reason": out.reason})

        run = ctl.run(duration_s, stop=stop, on_tick=on_tick)
        adapter.stop()
        summary = run.summary()
        reports.put({"type": "done", "summary": {
            "cycles": summary["cycles"], "fresh": summary["fresh"], "stale": summary["stale"],
            "invalid": summary["invalid"], "late_cycles": summary["late_cycles"],
            "rmse": [_finite(v) for v in summary["rmse"]], "reconnects": adapter.total_reconnects}})
    except Exception as exc:  # the page shows why the twin stopped; the service goes on
        reports.put({"type": "error", "detail": f"{type(exc).__name__}: {exc}"})


def diagnose_worker(robot: str, path: str, out_dir: str, reports: Any) -> None:
    """`wrench diagnose --robot robot --real path --out out_dir`, reporting its progress."""
    try:
        from service.diagnosis.api import diagnose
        from service.recordings import load_recording
        from service.robots import get_robot

        reports.put({"type": "progress", "stage": "reading the recording", "done": 0.0})
        rob = get_robot(robot)
        rec = load_recording(path, robot=rob)
        report = diagnose(rec, rob, progress=lambda stage, done: reports.put(
            {"type": "progress", "stage": stage, "done": float(done)}))
        report.write(out_dir)
        reports.put({"type": "done", "verdict": report.data["verdict"], "named": list(report.named),
                     "files": sorted(p.name for p in Path(out_dir).iterdir())})
    except Exception as exc:
        reports.put({"type": "error", "detail": str(exc) if isinstance(exc, WrenchError)
                     else f"{type(exc).__name__}: {exc}"})


def eval_worker(model: str, registry: str | None, path: str, name: str, out_dir: str, reports: Any) -> None:
    """`wrench eval --model model --data path --plot out_dir/eval.png --json`, reporting its stages."""
    try:
        from service.offline.run import contact_spec, load_model, recording_for, run_offline
        from service.offline.score import flag_counts, plot_scores, score, truth_in_answer_terms

        reports.put({"type": "progress", "stage": "loading the model and the recording", "done": 0.0})
        bundle = load_model(model, registry)
        rec = recording_for(bundle, path)
        if rec.wrench is None:
            raise ValueError(f"{name} has no ground-truth wrench (f_x .. m_z columns) to score against")
        spec = contact_spec(bundle)
        reports.put({"type": "progress", "stage": f"estimating {rec.n_samples} samples", "done": 0.2})
        result = run_offline(bundle, rec, spec, name)
        truth = truth_in_answer_terms(result, rec)
        scores = score(result, truth)
        quantity = result.meta.get("contact", {}).get("model", "wrench")
        what = ("external joint torque" if quantity == "joint_torque"
                else f"{quantity} in {result.meta['frame']} axes")
        title = f"{bundle.robot_id}/{bundle.version} on {name}: {what}, {rec.n_samples} samples"
        reports.put({"type": "progress", "stage": "plotting", "done": 0.8})
        plot_scores(result, truth, scores, Path(out_dir) / "eval.png", title)
        reports.put({"type": "done", "title": title, "model": f"{bundle.robot_id}/{bundle.version}",
                     "frame": result.meta["frame"], "contact": result.meta.get("contact"),
                     "scores": [s.to_dict() for s in scores], "flags": flag_counts(result),
                     "n_samples": int(rec.n_samples), "files": ["eval.png"]})
    except Exception as exc:
        reports.put({"type": "error", "detail": str(exc) if isinstance(exc, WrenchError)
                     else f"{type(exc).__name__}: {exc}"})


# --- the service side ---------------------------------------------------------------------------------------------
@dataclass
class Job:
    """One worker and what it reported (read by the routes under `lock`)."""

    id: str
    kind: str  # twin | diagnose | eval
    params: dict[str, Any]
    out_dir: Path
    state: str = "starting"  # starting | running | done | error | stopped
    stage: str = ""
    done: float = 0.0
    detail: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    result: dict[str, Any] = field(default_factory=dict)
    samples: deque[tuple[int, dict[str, Any]]] = field(default_factory=lambda: deque(maxlen=KEEP_SAMPLES))
    n_samples: int = 0
    started: float = field(default_factory=time.time)
    lock: threading.Lock = field(default_factory=threading.Lock)
    process: Any = None
    stop: Any = None

    @property
    def active(self) -> bool:
        return self.state in ("starting", "running")

    def view(self, since: int = -1, limit: int = 300) -> dict[str, Any]:
        """The job's state; a twin's samples after index `since`, at most the newest `limit`.

        A page that fell behind skips ahead: it shows the last seconds, and one answer stays small on the loop.
        """
        with self.lock:
            out = {"id": self.id, "kind": self.kind, "params": self.params, "state": self.state,
                   "stage": self.stage, "done": self.done, "detail": self.detail, "info": self.info,
                   "result": self.result, "n_samples": self.n_samples, "started": self.started}
            if self.kind == "twin":
                newest = itertools.islice(reversed(self.samples), limit)
                fresh = list(itertools.takewhile(lambda pair: pair[0] > since, newest))
                out["samples"] = [dict(s, i=i) for i, s in reversed(fresh)]
            return out


class ConsoleJobs:
    """The console's jobs of one service instance; at most `max_twins` twins and `max_jobs` analyses at once."""

    def __init__(self, root: Path | None = None, max_twins: int = 2, max_jobs: int = 2, keep_finished: int = 20):
        self._root = Path(root) if root is not None else None
        self._own_root = False
        self.max_twins = max_twins
        self.max_jobs = max_jobs
        self.keep_finished = keep_finished
        self._jobs: dict[str, Job] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._ctx = mp.get_context("spawn")  # a fork would copy the service's threads and event loop

    @property
    def root(self) -> Path:
        """Where the jobs write (a temporary directory made on the first job: most service instances have none)."""
        if self._root is None:
            self._root = Path(tempfile.mkdtemp(prefix="wrench-console-"))
            self._own_root = True
            atexit.register(self.close)  # the service's process ends: its workers and their files go with it
        return self._root

    def get(self, job_id: str) -> Job:
        job = self._jobs.get(job_id)
        if job is None:
            raise UnknownJob(job_id)
        return job

    def list(self) -> list[Job]:
        return list(self._jobs.values())

    def _new(self, kind: str, params: dict[str, Any]) -> Job:
        with self._lock:
            running = [j for j in self._jobs.values() if j.active and (j.kind == "twin") == (kind == "twin")]
            limit = self.max_twins if kind == "twin" else self.max_jobs
            if len(running) >= limit:
                raise ConsoleBusy("twin sessions" if kind == "twin" else "analyses", limit)
            self._prune()
            job_id = f"{kind[0]}{next(self._ids)}"
            out = self.root / job_id
            out.mkdir(parents=True, exist_ok=True)
            job = Job(job_id, kind, params, out)
            self._jobs[job_id] = job
            return job

    def _prune(self) -> None:
        """Forget the oldest finished jobs beyond keep_finished, with their files (uploads, reports)."""
        finished = [j for j in self._jobs.values() if not j.active]
        for job in finished[:max(0, len(finished) - self.keep_finished)]:
            del self._jobs[job.id]
            shutil.rmtree(job.out_dir, ignore_errors=True)

    def _launch(self, job: Job, target: Any, args: tuple[Any, ...]) -> Job:
        reports = self._ctx.Queue()
        job.process = self._ctx.Process(target=target, args=(*args, reports), daemon=True,
                                        name=f"wrench-console-{job.id}")
        job.process.start()
        threading.Thread(target=self._drain, args=(job, reports), daemon=True, name=f"console-{job.id}").start()
        return job

    def start_twin(self, robot: str, url: str, duration_s: float) -> Job:
        job = self._new("twin", {"robot": robot, "duration_s": duration_s})
        stop = self._ctx.Event()
        job.stop = stop
        reports = self._ctx.Queue()
        job.process = self._ctx.Process(target=twin_worker, args=(robot, url, duration_s, PLOT_HZ, reports, stop),
                                        daemon=True, name=f"wrench-console-{job.id}")
        job.process.start()
        threading.Thread(target=self._drain, args=(job, reports), daemon=True, name=f"console-{job.id}").start()
        return job

    def start_diagnose(self, robot: str, recording: Path, name: str) -> Job:
        job = self._new("diagnose", {"robot": robot, "recording": name})
        path = self._keep(job, recording, name)
        return self._launch(job, diagnose_worker, (robot, str(path), str(job.out_dir)))

    def start_eval(self, model: str, registry: Path | None, recording: Path, name: str) -> Job:
        job = self._new("eval", {"model": model, "recording": name})
        path = self._keep(job, recording, name)
        return self._launch(job, eval_worker, (model, None if registry is None else str(registry), str(path), name,
                                               str(job.out_dir)))

    def _keep(self, job: Job, recording: Path, name: str) -> Path:
        path = job.out_dir / f"recording{Path(name).suffix.lower()}"
        shutil.move(str(recording), path)
        return path

    def stop(self, job_id: str) -> Job:
        job = self.get(job_id)
        if job.stop is not None:
            job.stop.set()  # the twin ends its loop and closes its session
        elif job.active and job.process is not None:
            job.process.terminate()
        return job

    def close(self) -> None:
        """Stop every worker; remove the jobs' directory when this object made it."""
        for job in self.list():
            if job.process is not None and job.process.is_alive():
                if job.stop is not None:
                    job.stop.set()
                job.process.terminate()
                job.process.join(timeout=5.0)
        if self._own_root and self._root is not None:
            shutil.rmtree(self._root, ignore_errors=True)

    def file(self, job_id: str, name: str) -> Path:
        job = self.get(job_id)
        path = (job.out_dir / name).resolve()
        if path.parent != job.out_dir.resolve() or not path.is_file() or path.name.startswith("recording"):
            raise JobFileMissing(name)
        return path

    def _drain(self, job: Job, reports: Any) -> None:
        """Copy the worker's reports into the job until it ends (then say why, if it did not)."""
        ended = False
        while not ended:
            try:
                msg = reports.get(timeout=0.5)
            except queue_mod.Empty:
                if job.process.is_alive():
                    continue
                try:
                    msg = reports.get(timeout=1.0)  # the last reports may still be in the pipe
                except queue_mod.Empty:
                    with job.lock:
                        if job.active:
                            code = job.process.exitcode
                            job.state = "stopped" if job.stop is not None and job.stop.is_set() else "error"
                            job.detail = job.detail or f"the worker ended (exit code {code}) without a result"
                    return
            ended = self._apply(job, msg)
        job.process.join(timeout=10.0)

    @staticmethod
    def _apply(job: Job, msg: dict[str, Any]) -> bool:
        kind = msg.pop("type")
        with job.lock:
            if kind == "stage":
                job.state, job.stage = "running", msg["text"]
            elif kind == "progress":
                job.state, job.stage, job.done = "running", msg["stage"], msg["done"]
            elif kind == "session":
                job.state, job.info = "running", msg
                job.stage = "streaming" if not msg["problem"] else msg["problem"]
            elif kind == "sample":
                job.samples.append((job.n_samples, msg))
                job.n_samples += 1
            elif kind == "done":
                stopped = job.stop is not None and job.stop.is_set()
                job.state, job.done, job.result = ("stopped" if stopped else "done"), 1.0, msg
                job.stage = "stopped" if stopped else "done"
                return True
            elif kind == "error":
                job.state, job.detail = "error", msg["detail"]
                return True
        return False
