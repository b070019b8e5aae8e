"""HTTP routes: estimates, robots and models, registry writes, health, readiness and metrics."""

from __future__ import annotations

import asyncio
import dataclasses
import datetime as dt
import hmac
import tempfile
import time
from collections.abc import AsyncIterator
from typing import IO, Any

import numpy as np
from fastapi import APIRouter, Depends, Request, Response
from fastapi.responses import StreamingResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.formparsers import MultiPartException, MultiPartParser

from service.api.codec import (
    FLAG_STALE_MODEL,
    channel_spec,
    dumps_json,
    dumps_msgpack,
    estimate_answer,
    loads_json,
    loads_msgpack,
    parse_request,
    request_contact,
)
from service.api.errors import BodyTooLarge, InvalidField
from service.api.metrics import CONTENT_TYPE, STAGES
from service.api.schemas import (
    ErrorBody,
    EstimateRequest,
    EstimateResponse,
    Health,
    Readiness,
    RegistryChange,
    RobotList,
    VersionList,
)
from service.api.state import estimate_locked
from service.api.validate import check_estimate, token_transport
from service.errors import WrenchError
from service.estimators.base import JointInputs, WrenchEstimate
from service.estimators.contact import ContactAnswer, ContactSpec
from service.estimators.jacobian import WEAK_DIRECTION_RATIO

JSON = "application/json"
MSGPACK = "application/msgpack"
_bearer_scheme = HTTPBearer(auto_error=False, description="the registry token (WRENCH_TOKEN)")


async def bearer(request: Request,
                 credentials: HTTPAuthorizationCredentials | None = Depends(_bearer_scheme)) -> Any:
    """The registry token of a write, refused when it came over plaintext from another machine (token_transport)."""
    if credentials is not None:
        token_transport(request.app.state.wrench.settings, request.url.scheme,
                        request.client.host if request.client else None)
    return credentials


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    return {code: {"model": ErrorBody} for code in codes}


def json_response(obj: Any, status: int = 200) -> Response:
    return Response(dumps_json(obj), status_code=status, media_type=JSON)


def _builtin(obj: Any) -> Any:
    """numpy arrays and scalars inside an answer -> lists and floats (for msgpack)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        return {k: _builtin(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_builtin(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def check_declared_length(declared: str | None, limit: int) -> None:
    """A Content-Length header (None: absent) that is no integer (422) or above `limit` bytes (413) is refused."""
    if declared is not None:
        try:
            size = int(declared)
        except ValueError:
            raise InvalidField("content-length", "not an integer") from None
        if size > limit:
            raise BodyTooLarge(limit)


async def limited_stream(request: Request, limit: int) -> AsyncIterator[bytes]:
    """The request body's chunks as they arrive, refused with 413 beyond `limit` bytes (Content-Length or streamed)."""
    check_declared_length(request.headers.get("content-length"), limit)
    total = 0
    async for chunk in request.stream():
        total += len(chunk)
        if total > limit:
            raise BodyTooLarge(limit)
        yield chunk


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused with 413 as soon as it exceeds `limit` bytes (Content-Length or streamed)."""
    body = b"".join([chunk async for chunk in limited_stream(request, limit)])
    request._body = body  # later readers of the request see the cached body
    return body


async def spool_body(request: Request, limit: int, out: Any) -> int:
    """Write the request body to the file `out` as it arrives, refused with 413 beyond `limit` bytes; its size."""
    total = 0
    async for chunk in limited_stream(request, limit):
        total += len(chunk)
        out.write(chunk)  # page cache: microseconds per chunk
    return total


def _size(fh: IO[bytes]) -> int:
    fh.seek(0, 2)
    size = fh.tell()
    fh.seek(0)
    return size


async def decode_with_bundle(state: Any, robot: str, body: bytes, ctype: str) -> tuple[Any, Any]:
    """A small estimate body decoded (JSON, or MessagePack by its content type) and the bundle it asks for."""
    obj = loads_msgpack(body) if "msgpack" in ctype else loads_json(body)
    version = obj.get("version") if isinstance(obj, dict) else None
    version = version if isinstance(version, str) else None
    bundle = state.loaded_bundle(robot, version)
    if bundle is None:  # a load or a version lookup takes the registry's lock: off the loop
        bundle = await asyncio.to_thread(state.bundle, robot, version)
    return obj, bundle


async def estimate_batch(bundle: Any, inputs: JointInputs, chunk: int) -> WrenchEstimate:
    """bundle.estimate(inputs), in chunks with a yield to the event loop between them (streams keep flowing).

    A stateful estimator's batch is one fresh session stepped through the chunks in order: the same numbers.
    """
    n = inputs.n_samples
    if n <= chunk:
        return estimate_locked(bundle, inputs)
    session = bundle.session() if bundle.estimator.stateful else None
    parts = []
    for start in range(0, n, chunk):
        part = inputs.slice(slice(start, start + chunk))
        parts.append(session.step(part) if session is not None else estimate_locked(bundle, part))
        await asyncio.sleep(0)
    return WrenchEstimate.concat(parts)


async def contact_batch(bundle: Any, est: WrenchEstimate, q: np.ndarray, spec: ContactSpec,
                        chunk: int) -> ContactAnswer:
    """The contact answer of a batch; a large one runs in a worker thread (the loop keeps serving streams)."""
    stage = bundle.contact
    if est.n_samples <= chunk:
        return stage.answer(est, q, spec)
    return await asyncio.to_thread(stage.answer, est, q, spec)


#: A large answer is written in slices of this size: one write of tens of MB would copy it whole on the loop.
ANSWER_SLICE_BYTES = 256 << 10


def _chunked(out: bytes, media: str) -> Response:
    if len(out) <= ANSWER_SLICE_BYTES:
        return Response(out, media_type=media)
    view = memoryview(out)

    async def slices() -> AsyncIterator[bytes]:
        for start in range(0, len(view), ANSWER_SLICE_BYTES):
            yield bytes(view[start:start + ANSWER_SLICE_BYTES])

    return StreamingResponse(slices(), media_type=media, headers={"content-length": str(len(out))})


def _n_rows(obj: Any) -> int:
    """Samples in a decoded request (the length of q, or of the first batched channel); 1 for one sample."""
    if not isinstance(obj, dict):
        return 1
    for name in ("q", "tendon_pos", "tau", "cur"):
        v = obj.get(name)
        if isinstance(v, list) and v and isinstance(v[0], list):
            return len(v)
    return 1


def _estimate_now(state: Any, robot: str, bundle: Any, estimator_bundle: Any, obj: Any, binary_out: bool,
                  t0: float) -> tuple[bytes, str, str, int]:
    """(answer bytes, media type, model kind, samples) of a decoded request, estimated on `estimator_bundle`."""
    settings = state.settings
    metrics = state.metrics
    kind = bundle.manifest.kind
    parsed = parse_request(obj, state.limits(bundle.robot), settings.joint_limit_policy, settings.max_batch,
                           channel_spec(bundle))
    spec = request_contact(bundle, obj.get("contact"))
    t1 = time.perf_counter()
    inputs = parsed.inputs
    est = estimate_locked(estimator_bundle, inputs)  # a stateful model: the batch is one fresh session
    contact = None if spec is None else estimator_bundle.contact.answer(est, inputs.q, spec)
    check_estimate(est, contact, parsed.single)  # NaN/Inf out of the solve: a 422 naming it, never a success
    t2 = time.perf_counter()
    flags = est.flags | parsed.limit_flags
    if state.active_version(robot) != bundle.version:
        flags = flags | FLAG_STALE_MODEL
    answer = estimate_answer(est, flags, robot=robot, version=bundle.version, kind=kind, single=parsed.single,
                             weak_ratio=WEAK_DIRECTION_RATIO, contact=contact)
    if binary_out:
        out, media = dumps_msgpack(_builtin(answer)), MSGPACK
    else:
        out, media = dumps_json(answer), JSON
    t3 = time.perf_counter()
    stages = getattr(estimator_bundle.estimator, "last_stage_seconds", None)
    if stages:
        for stage, seconds in stages.items():
            if stage in STAGES:
                metrics.stage_seconds.labels(stage, robot, kind).observe(seconds)
    metrics.stage_seconds.labels("parse", robot, kind).observe(t1 - t0)
    metrics.stage_seconds.labels("estimate", robot, kind).observe(t2 - t1)
    metrics.stage_seconds.labels("serialise", robot, kind).observe(t3 - t2)
    metrics.request_seconds.labels(robot, kind).observe(t3 - t0)
    metrics.estimates.labels(robot, kind, "http").inc(est.n_samples)
    return out, media, kind, est.n_samples


def _estimate_large(state: Any, robot: str, body: bytes, ctype: str, binary_out: bool,
                    t0: float) -> tuple[bytes, str, str, int]:
    """`_estimate_now` for a large body, in a worker thread: decode, look up, estimate on the batch copy."""
    obj = loads_msgpack(body) if "msgpack" in ctype else loads_json(body)
    del body
    version = obj.get("version") if isinstance(obj, dict) else None
    bundle = state.bundle(robot, version if isinstance(version, str) else None)
    return _estimate_now(state, robot, bundle, state.batch_copy(bundle), obj, binary_out, t0)


def _version_entry(info: Any) -> dict[str, Any]:
    d = dataclasses.asdict(info) if dataclasses.is_dataclass(info) else dict(vars(info))  # type: ignore[arg-type]
    created = d.get("created")
    if isinstance(created, dt.datetime | dt.date):
        d["created"] = created.isoformat()
    elif created is not None:
        d["created"] = str(created)
    return {k: d.get(k) for k in ("version", "kind", "created", "active", "valid", "problem", "name", "sha256")}


ESTIMATE_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            JSON: {"schema": EstimateRequest.model_json_schema()},
            MSGPACK: {"schema": EstimateRequest.model_json_schema()},
        },
    }
}


def build_router(state: Any) -> APIRouter:
    r = APIRouter()
    settings = state.settings
    metrics = state.metrics
    batch_slots = asyncio.Semaphore(settings.batch_workers)

    def check_token(credentials: HTTPAuthorizationCredentials | None) -> str:
        """Refuse a write before its body is read (the registry checks the token again)."""
        from service.bundles.registry import RegistryTokenInvalid, RegistryTokenMissing, RegistryWritesDisabled

        if settings.token is None:
            raise RegistryWritesDisabled()
        if credentials is None or not credentials.credentials:
            raise RegistryTokenMissing()
        if not hmac.compare_digest(credentials.credentials.encode(), settings.token.encode()):
            raise RegistryTokenInvalid()
        return credentials.credentials

    # --- health ---------------------------------------------------------------------------------------------------
    @r.get("/healthz", response_model=Health, tags=["health"])
    async def healthz() -> Response:
        """The process is up."""
        return Response(b'{"status":"ok"}', media_type=JSON)

    @r.get("/readyz", response_model=Readiness, responses={503: {"model": Readiness}}, tags=["health"])
    async def readyz() -> Response:
        """Every robot's active bundle loaded and passed a dry-run estimate."""
        ready = state.is_ready
        return json_response({"ready": ready, "robots": state.ready}, 200 if ready else 503)

    @r.get("/metrics", tags=["health"], responses={200: {"content": {CONTENT_TYPE: {}}}})
    async def metrics_route() -> Response:
        """Prometheus metrics."""
        return Response(metrics.render(), media_type=CONTENT_TYPE)

    # --- robots and models -------------------------------------------------------------------------------------------
    @r.get("/v1/robots", response_model=RobotList, tags=["robots"])
    async def robots() -> Response:
        """The robots this server has models for, with their active version."""
        out = []
        for rid in state.robots():
            entry: dict[str, Any] = {"id": rid}
            try:
                b = state.bundle(rid)
                entry |= {"name": b.robot.name, "dof": b.robot.dof, "joint_names": list(b.robot.joint_names),
                          "sensing": b.robot.sensing_mode, "version": b.version, "kind": b.manifest.kind}
            except WrenchError as exc:
                entry["problem"] = str(exc)
            out.append(entry)
        return json_response({"robots": out})

    @r.get("/v1/robots/{robot}/models", response_model=VersionList, responses=_errors(404), tags=["robots"])
    async def models(robot: str) -> Response:
        """The model versions of one robot (active, valid, problem)."""
        if robot not in state.robots():
            state.bundle(robot)  # 404 naming the robots there are
        versions = await asyncio.to_thread(state.registry.versions, robot)  # may verify bundles: off the loop
        return json_response({"robot": robot, "versions": [_version_entry(v) for v in versions]})

    # --- estimates ----------------------------------------------------------------------------------------------------
    @r.post("/v1/robots/{robot}/wrench", response_model=EstimateResponse, openapi_extra=ESTIMATE_BODY,
            responses=_errors(400, 404, 413, 422), tags=["estimate"])
    async def wrench(robot: str, request: Request) -> Response:
        """Contact wrench for one sample or a batch (JSON, or MessagePack with Content-Type application/msgpack)."""
        t0 = time.perf_counter()
        body = await read_body(request, settings.max_body_bytes)  # 413 from Content-Length, before any read
        ctype = request.headers.get("content-type", "")
        binary_out = "msgpack" in request.headers.get("accept", "")
        if len(body) <= settings.large_body_bytes:
            obj, bundle = await decode_with_bundle(state, robot, body, ctype)
            if _n_rows(obj) <= settings.large_batch_samples:
                out, media, _, _ = _estimate_now(state, robot, bundle, bundle, obj, binary_out, t0)
                return Response(out, media_type=media)
            del obj
        # A large request: decoded, estimated and encoded away from the loop, batch_workers at a time (memory):
        # in a worker process (service.api.batchpool: the GIL stays free for the streams), or with
        # batch_process off in a worker thread on the bundle's own batch copy (estimators are not thread-safe).
        async with batch_slots:
            if settings.batch_process:
                state.loaded_bundle(robot)  # an unknown robot: 404 here
                active = state.active_version(robot)
                out, media, kind, n, _ = await state.batch_pool.estimate(robot, active, body, ctype, binary_out)
                del body
                metrics.request_seconds.labels(robot, kind).observe(time.perf_counter() - t0)
                metrics.estimates.labels(robot, kind, "http").inc(n)
            else:
                out, media, _, _ = await asyncio.to_thread(_estimate_large, state, robot, body, ctype, binary_out,
                                                           t0)
        return _chunked(out, media)

    # --- registry writes -------------------------------------------------------------------------------------------
    write_lock = asyncio.Lock()

    async def write(fn: Any, *args: Any) -> None:
        """One registry write at a time, in a worker thread (the loop keeps serving); then re-check readiness."""
        async with write_lock:
            try:
                await asyncio.to_thread(fn, *args)
            finally:
                state.changed()

    write_errors = _errors(400, 401, 403, 404, 409, 413, 422)

    @r.put("/v1/robots/{robot}/models/{version}", status_code=201, response_model=RegistryChange,
           responses=write_errors, tags=["registry"],
           openapi_extra={"requestBody": {"content": {
               "application/x-tar": {"schema": {"type": "string", "format": "binary"}},
               "multipart/form-data": {"schema": {"type": "object", "properties": {
                   "bundle": {"type": "string", "format": "binary"},
                   "files": {"type": "array", "items": {"type": "string", "format": "binary"}}}}}}}})
    async def upload(robot: str, version: str, request: Request,
                     credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> Response:
        """Upload a bundle version: a tar of its directory (raw body or multipart `bundle`), or multipart `files`."""
        token = check_token(credentials)
        if not request.headers.get("content-type", "").startswith("multipart/form-data"):
            # A raw tar goes to a temporary file as it arrives: concurrent uploads wait for the one registry
            # write on disk, not in memory; the registry unpacks from the file in the write's worker thread.
            with tempfile.TemporaryFile() as spool:
                if not await spool_body(request, settings.max_upload_bytes, spool):
                    raise InvalidField("body", "empty upload: send the bundle as a tar")
                spool.seek(0)
                await write(state.registry.upload, robot, version, spool, token)
            return json_response({"robot": robot, "version": version, "active": state.active_version(robot)}, 201)
        # The parts are parsed as the body arrives (413 beyond the limit) and each file part is spooled to a
        # temporary file, so concurrent uploads wait for the registry write on disk, not in memory.
        data: IO[bytes] | dict[str, IO[bytes]]
        try:
            form = await MultiPartParser(request.headers, limited_stream(request, settings.max_upload_bytes),
                                         max_files=512, max_part_size=settings.max_upload_bytes).parse()
        except MultiPartException as exc:
            raise InvalidField("body", f"not a readable multipart form: {exc.message}") from None
        try:
            part = form.get("bundle")
            if part is not None and not isinstance(part, str):
                data = part.file
            else:
                files = [f for f in form.getlist("files") if not isinstance(f, str)]
                if not files:
                    raise InvalidField("bundle", "a multipart upload needs a file field 'bundle' (a tar) or "
                                                 "'files' fields named by their path in the bundle")
                data = {str(f.filename): f.file for f in files}
            if not data or (not isinstance(data, dict) and _size(data) == 0):
                raise InvalidField("body", "empty upload: send the bundle as a tar")
            await write(state.registry.upload, robot, version, data, token)
        finally:
            await form.close()
        return json_response({"robot": robot, "version": version, "active": state.active_version(robot)}, 201)

    @r.post("/v1/robots/{robot}/models/{version}/activate", response_model=RegistryChange, responses=write_errors,
            tags=["registry"])
    async def activate(robot: str, version: str,
                       credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> Response:
        """Make a version the robot's default (running sessions keep theirs)."""
        token = check_token(credentials)
        await write(state.registry.activate, robot, version, token)
        return json_response({"robot": robot, "version": version, "active": state.active_version(robot)})

    @r.post("/v1/robots/{robot}/rollback", response_model=RegistryChange, responses=write_errors, tags=["registry"])
    async def rollback(robot: str, credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> Response:
        """Re-activate the robot's previously active version."""
        token = check_token(credentials)
        await write(state.registry.rollback, robot, token)
        return json_response({"robot": robot, "active": state.active_version(robot)})

    @r.post("/v1/registry/reload", response_model=RegistryChange, responses=write_errors, tags=["registry"])
    async def reload(credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> Response:
        """Re-read the registry directory (new versions, activations made on disk); no restart, no dropped request."""
        check_token(credentials)
        metrics.bundle_reloads.inc()
        await write(state.registry.reload)
        return json_response({"robots": state.robots()})

    return r
