"""Service settings: environment variables with the WRENCH_ prefix (tests build their own `Settings`)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import AliasChoices, Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the service reads from its environment; `WRENCH_<NAME>` sets `<name>`."""

    model_config = SettingsConfigDict(env_prefix="WRENCH_", extra="ignore", populate_by_name=True)

    registry: Path | None = Field(
        default=None, description="bundle registry directory (default: the repo's models/)")
    token: str | None = Field(
        default=None, validation_alias=AliasChoices("WRENCH_TOKEN", "WRENCH_REGISTRY_TOKEN"),
        description="bearer token of the registry write routes (WRENCH_TOKEN or WRENCH_REGISTRY_TOKEN); "
                    "unset = writes disabled")
    max_body_bytes: int = Field(default=8 << 20, gt=0, description="largest estimate request body (413 above)")
    max_upload_bytes: int = Field(default=64 << 20, gt=0, description="largest bundle upload (413 above)")
    max_batch: int = Field(default=200_000, gt=0, description="most samples in one estimate request")
    batch_chunk: int = Field(
        default=2048, gt=0, description="samples estimated between two yields to the event loop")
    joint_limit_policy: Literal["flag", "refuse"] = Field(
        default="flag",
        description="a joint outside its limits: flag the answer (joint_limit) or refuse the sample (422)")
    queue_size: int = Field(
        default=256, gt=0, description="answers a streaming session buffers for a slow consumer")
    slow_consumer: Literal["drop-oldest", "close"] = Field(
        default="drop-oldest",
        description="full answer queue: drop the oldest answer (counted) or close the session")
    max_sessions: int = Field(
        default=64, gt=0, description="concurrent streaming sessions (WebSocket + gRPC), counted from the accept "
                                      "(a connection still in its hello counts)")
    max_sessions_per_client: int = Field(
        default=16, gt=0, description="concurrent streaming sessions from one client address")
    hello_timeout_s: float = Field(
        default=2.0, gt=0, description="seconds a new stream may take to send its hello (then closed)")
    deadline_periods: float = Field(
        default=2.0, gt=0, description="default deadline of a streamed sample, in sample periods of the hello's "
                                       "rate_hz (a hello may set deadline_s instead)")
    fold_max: int = Field(
        default=16, ge=0, description="skipped samples a stateful model still steps through (in one batched call) "
                                      "before the newest; older skipped ones are a gap in its state")
    batch_window_us: float = Field(
        default=150.0, ge=0, le=10_000,
        description="cross-session batching of stateless models: how long the first streamed sample of a batch "
                    "waits for other sessions' samples of the same model, µs (the batch runs earlier when every "
                    "session has sent, or at a waiting sample's deadline); 0: only samples ready in the same "
                    "event-loop turn")
    batch_models: Literal["measured", "stateless", "none"] = Field(
        default="measured",
        description="which models are batched across sessions: 'measured': the stateless ones whose batch "
                    "saves at least 50 µs per sample against a sample alone, timed at startup for the active models "
                    "(else when a model's first stream opens; wrench_batch_saving_seconds); 'stateless': every "
                    "stateless model; 'none': no model")
    large_batch_samples: int = Field(
        default=4096, gt=0, description="estimate requests with more samples run in a worker thread, in chunks")
    large_body_bytes: int = Field(
        default=256 << 10, gt=0, description="estimate request bodies above this size are parsed in a worker thread")
    batch_workers: int = Field(
        default=1, gt=0, description="large estimate requests served at once (others wait; bounds memory)")
    batch_process: bool = Field(
        default=True, description="serve large estimate requests in worker processes (else worker threads, "
                                  "which hold the GIL while they decode and encode)")
    max_rate_hz: float = Field(default=10_000.0, gt=0, description="highest sample rate a hello may declare")
    drift_time_constant_s: float = Field(
        default=30.0, gt=0, description="default drift-tracking low-pass time constant, s")
    preload: bool = Field(default=True, description="load every robot's default bundle and dry-run it at startup")
    grpc_port: int | None = Field(default=None, description="gRPC port (None: no gRPC server)")
    grpc_host: str = Field(default="127.0.0.1", description="gRPC bind address")
    stream_port: int | None = Field(
        default=None, description="port of the lean WebSocket stream (service.api.leanws: the same "
                                  "/v1/robots/{robot}/stream protocol at a lower cost per sample; None: not served)")
    stream_host: str = Field(default="127.0.0.1", description="bind address of the lean WebSocket stream")
    http_fast_path: bool = Field(
        default=True, description="answer small estimate requests (POST /v1/robots/{robot}/wrench) in a raw ASGI "
                                  "middleware, before FastAPI's routing (service.api.fastpath); the same answers "
                                  "and errors")
    naive_stream: bool = Field(
        default=False, description="also serve /stream-naive (pydantic per message; benchmarks only)")
    # --- parsing caps (service.api.codec.ParseLimits): checked while or right after decoding ---------------------
    max_json_depth: int = Field(
        default=16, ge=3, description="deepest nesting of arrays/objects in a body or frame (a batch needs 3)")
    max_string_chars: int = Field(
        default=256, ge=16, description="longest key or string value in a body or frame")
    max_keys: int = Field(default=64, ge=16, description="most keys in any one object of a body or frame")
    max_msgpack_items: int = Field(
        default=2_000_000, gt=0, description="most elements of one MessagePack array (JSON: bounded by "
                                             "max_body_bytes)")
    max_frame_bytes: int = Field(
        default=1 << 20, gt=0, description="largest WebSocket message (uvicorn ws_max_size; bigger ones close "
                                           "the connection with 1009)")
    # --- transport security (deploy/README.md) -------------------------------------------------------------------
    allowed_origins: list[str] = Field(
        default_factory=list, description="WebSocket Origin allow-list besides the service's own origin; clients "
                                          "that send no Origin (controllers, scripts) are always let in; '*' "
                                          "allows every origin")
    tls_certfile: Path | None = Field(
        default=None, description="PEM certificate chain: serve HTTP/WebSocket over TLS (and gRPC, with "
                                  "tls_keyfile)")
    tls_keyfile: Path | None = Field(default=None, description="PEM private key of tls_certfile")
    tls_client_ca: Path | None = Field(
        default=None, description="PEM CA bundle: require client certificates signed by it (mutual TLS)")
    allow_plaintext_token: bool = Field(
        default=False, description="accept the registry token over plaintext on a non-loopback address "
                                   "(refused by default: the token would travel in the clear)")
