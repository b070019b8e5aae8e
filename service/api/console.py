"""The commissioning console: a web page at /ui served by the service itself (docs/console.md).

Static files from service/api/ui/ (no build step, nothing fetched at run time) and a small JSON API under
/ui/api for what the /v1 routes do not already answer: the registry's manifests and activation history, twin
sessions started from the page, and diagnoses and evaluations of uploaded recordings (service.api.console_jobs:
worker processes, never the event loop).

Access: from this machine (loopback) the console's reads and its jobs are open, as `wrench demo` and
`wrench diagnose` are to a local user; from another machine every /ui/api call needs the registry token
(`Authorization: Bearer <WRENCH_TOKEN>`, refused over plaintext unless WRENCH_ALLOW_PLAINTEXT_TOKEN), so no
console is open to the network when no token is set. Registry writes (activate, roll back) go to the /v1 routes
with the token, as from any client. Writes from a browser must come from the service's own page or an allowed
origin (the WebSocket's Origin rule, WRENCH_ALLOWED_ORIGINS). TLS is the service's own (same server).
"""

from __future__ import annotations

import asyncio
import hmac
import json
import tempfile
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Request, Response
from fastapi.responses import FileResponse, RedirectResponse

from service.api.codec import dumps_json
from service.api.console_jobs import MAX_TWIN_S, ConsoleJobs, Job
from service.api.validate import is_loopback, token_transport
from service.api.ws import origin_allowed
from service.errors import WrenchError, short

UI_DIR = Path(__file__).with_name("ui")
#: The files the page is made of (served from UI_DIR; nothing else there is reachable).
UI_FILES = {"index.html": "text/html; charset=utf-8", "console.js": "text/javascript; charset=utf-8",
            "plot.js": "text/javascript; charset=utf-8", "console.css": "text/css; charset=utf-8"}
RECORDING_SUFFIXES = (".parquet", ".csv")
JSON = "application/json"


class ConsoleAccessRefused(WrenchError):
    http_status = 401

    def __init__(self, client: str | None):
        super().__init__(f"the console's data is open on this machine only; from {client or 'another machine'} "
                         "send the registry token (Authorization: Bearer <WRENCH_TOKEN>) over TLS")


class ConsoleOriginRefused(WrenchError):
    http_status = 403

    def __init__(self) -> None:
        super().__init__("this page is not the service's own console nor an allowed origin "
                         "(WRENCH_ALLOWED_ORIGINS)")


class ConsoleRequestInvalid(WrenchError):
    http_status = 422


class UploadTooLarge(WrenchError):
    http_status = 413

    def __init__(self, limit: int):
        super().__init__(f"recording larger than {limit} bytes (WRENCH_MAX_UPLOAD_BYTES); upload a shorter one")


def _json(obj: Any, status: int = 200) -> Response:
    return Response(dumps_json(obj), status_code=status, media_type=JSON)


def build_console_router(state: Any) -> APIRouter:
    """The /ui page and its /ui/api routes over one service's state."""
    r = APIRouter(include_in_schema=False)
    settings = state.settings
    jobs = ConsoleJobs()
    state.console_jobs = jobs

    def access(request: Request, write: bool = False) -> None:
        """Loopback or the registry token; a browser's write from the service's own page or an allowed origin."""
        client = request.client.host if request.client else None
        if write and not origin_allowed(dict(request.scope), settings.allowed_origins):
            raise ConsoleOriginRefused()
        if is_loopback(client):
            return
        auth = request.headers.get("authorization", "")
        token = auth[7:].strip() if auth.lower().startswith("bearer ") else ""
        if settings.token is None or not token or not hmac.compare_digest(token.encode(), settings.token.encode()):
            raise ConsoleAccessRefused(client)
        token_transport(settings, request.url.scheme, client)

    @r.get("/ui")
    async def ui_root() -> Response:
        return RedirectResponse("/ui/", status_code=307)

    @r.get("/ui/")
    async def ui_index() -> Response:
        return FileResponse(UI_DIR / "index.html", media_type=UI_FILES["index.html"])

    @r.get("/ui/static/{name}")
    async def ui_file(name: str) -> Response:
        media = UI_FILES.get(name)
        if media is None:
            raise ConsoleRequestInvalid(f"no console file {short(name)}")
        return FileResponse(UI_DIR / name, media_type=media, headers={"Cache-Control": "no-cache"})

    # --- registry ---------------------------------------------------------------------------------------------------
    @r.get("/ui/api/registry/{robot}")
    async def registry(robot: str, request: Request) -> Response:
        """Versions with their manifest's provenance and benchmark figures, and the activation history."""
        access(request)
        if robot not in state.robots():
            state.bundle(robot)  # 404 naming the robots there are
        return _json(await asyncio.to_thread(_registry_view, state.registry, robot))

    # --- twin sessions ------------------------------------------------------------------------------------------------
    @r.post("/ui/api/twin")
    async def twin_start(request: Request) -> Response:
        """Start the robot's digital twin (the `wrench demo` scenario) streaming to this service."""
        access(request, write=True)
        body = await _small_json(request)
        robot = body.get("robot")
        duration = body.get("duration_s", 60.0)
        if not isinstance(robot, str) or robot not in state.robots():
            raise ConsoleRequestInvalid(f"robot: one of {', '.join(state.robots())}")
        if not isinstance(duration, int | float) or not 1.0 <= float(duration) <= MAX_TWIN_S:
            raise ConsoleRequestInvalid(f"duration_s: seconds between 1 and {MAX_TWIN_S:g}")
        return _json(_summary(jobs.start_twin(robot, _self_url(request), float(duration))), 201)

    @r.get("/ui/api/jobs")
    async def job_list(request: Request) -> Response:
        access(request)
        return _json({"jobs": [_summary(j) for j in jobs.list()]})

    @r.get("/ui/api/jobs/{job_id}")
    async def job_view(job_id: str, request: Request, since: int = -1) -> Response:
        """A job's state; a twin's samples after index `since` (the page asks for what it has not drawn)."""
        access(request)
        return _json(jobs.get(job_id).view(since))

    @r.delete("/ui/api/jobs/{job_id}")
    async def job_stop(job_id: str, request: Request) -> Response:
        access(request, write=True)
        return _json(_summary(jobs.stop(job_id)))

    @r.get("/ui/jobs/{job_id}/{name}")
    async def job_file(job_id: str, name: str, request: Request) -> Response:
        """A file a diagnosis or evaluation wrote (report.html and its PNGs, eval.png)."""
        access(request)
        return FileResponse(jobs.file(job_id, name))

    # --- uploads: diagnose and eval -----------------------------------------------------------------------------------
    @r.post("/ui/api/diagnose")
    async def diagnose(request: Request, robot: str, name: str) -> Response:
        """The body is the recording (.parquet or .csv, named by `name`); diagnosed against `robot`'s model."""
        access(request, write=True)
        if robot not in state.robots():
            raise ConsoleRequestInvalid(f"robot: one of {', '.join(state.robots())}")
        path = await _receive(request, name, settings.max_upload_bytes)
        return _json(_summary(jobs.start_diagnose(robot, path, name)), 201)

    @r.post("/ui/api/eval")
    async def evaluate(request: Request, model: str, name: str) -> Response:
        """The body is a recording with its ground-truth wrench; `model` is ROBOT or ROBOT/VERSION."""
        access(request, write=True)
        robot = model.split("/", 1)[0]
        if robot not in state.robots():
            raise ConsoleRequestInvalid(f"model: ROBOT or ROBOT/VERSION with ROBOT one of {', '.join(state.robots())}")
        path = await _receive(request, name, settings.max_upload_bytes)
        return _json(_summary(jobs.start_eval(model, state.registry.root, path, name)), 201)

    return r


def _summary(job: Job) -> dict[str, Any]:
    view = job.view(since=1 << 62)
    view.pop("samples", None)
    return view


def _self_url(request: Request) -> str:
    """The service as this process serves it, on the address the request came in on (a loopback connection)."""
    server = request.scope.get("server")
    scheme = "https" if request.url.scheme in ("https", "wss") else "http"
    if not server or server[1] is None:
        return f"{scheme}://{request.url.netloc}"
    host, port = server
    host = "127.0.0.1" if host in ("0.0.0.0", "") else ("[::1]" if host == "::" else host)
    return f"{scheme}://{host}:{port}"


async def _small_json(request: Request, limit: int = 4096) -> dict[str, Any]:
    body = await request.body()
    if len(body) > limit:
        raise ConsoleRequestInvalid(f"request body larger than {limit} bytes")
    try:
        obj = json.loads(body or b"{}")
    except ValueError as exc:
        raise ConsoleRequestInvalid(f"body is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ConsoleRequestInvalid("body: a JSON object")
    return obj


async def _receive(request: Request, name: str, limit: int) -> Path:
    """The upload streamed to a temporary file (at most `limit` bytes), named with the recording's suffix."""
    suffix = Path(name).suffix.lower()
    if suffix not in RECORDING_SUFFIXES:
        raise ConsoleRequestInvalid(f"name {short(name)}: a recording is a .parquet or .csv file")
    fh = tempfile.NamedTemporaryFile(prefix="wrench-upload-", suffix=suffix, delete=False)
    size = 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > limit:
                raise UploadTooLarge(limit)
            await asyncio.to_thread(fh.write, chunk)
    except BaseException:
        fh.close()
        Path(fh.name).unlink(missing_ok=True)
        raise
    fh.close()
    if size == 0:
        Path(fh.name).unlink(missing_ok=True)
        raise ConsoleRequestInvalid("the upload is empty: choose a recording file")
    return Path(fh.name)


def _registry_view(registry: Any, robot: str) -> dict[str, Any]:
    """Versions (newest first) with provenance and benchmark figures from their manifests; the ACTIVE history."""
    versions = []
    for info in registry.versions(robot):
        manifest: dict[str, Any] = {}
        path = registry.root / robot / info.version / "manifest.json"
        try:
            manifest = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
        versions.append({"version": info.version, "kind": info.kind, "created": info.created, "active": info.active,
                         "valid": info.valid, "problem": info.problem, "name": info.name,
                         "output_frame": manifest.get("output_frame"),
                         "provenance": manifest.get("provenance") or {},
                         "benchmarks": _benchmark_figures(manifest.get("benchmarks") or {})})
    history = [{"time": e.time, "action": e.action, "version": e.version} for e in registry.history(robot)]
    versions.sort(key=lambda v: v["created"] or "", reverse=True)  # stable: same-day versions keep their order
    return {"robot": robot, "writable": bool(registry.writable), "versions": versions, "history": history[::-1]}


def _benchmark_figures(bench: dict[str, Any]) -> list[dict[str, Any]]:
    """The manifest's benchmark entries that carry an RMSE (overall and per axis), as table rows."""
    rows = []
    for name, entry in bench.items():
        if isinstance(entry, dict) and isinstance(entry.get("rmse"), int | float):
            rows.append({"name": name, "rmse": entry["rmse"], "n": entry.get("n"),
                         "rmse_axes": entry.get("rmse_axes") or {}})
    return rows
