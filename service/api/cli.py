"""`wrench serve`: the estimation service (HTTP + WebSocket + gRPC + the lean stream port) in one uvicorn worker.

Kept light to import: `service.cli` imports this module to register the command; FastAPI, uvicorn and grpc load
only when the command runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

#: How the service runs uvicorn (also used by the benchmark): one worker, the fast loop and parsers, no
#: per-message compression (CPU per sample at 1 kHz), a 1 MiB bound on one incoming WebSocket message.
UVICORN: dict[str, Any] = {
    "loop": "uvloop", "http": "httptools", "ws": "websockets-sansio", "ws_per_message_deflate": False,
    "ws_max_size": 1 << 20, "timeout_graceful_shutdown": 5,
}


def serve(
    host: Annotated[str, typer.Option(help="bind address (127.0.0.1: this machine only)",
                                      envvar="WRENCH_HOST")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="HTTP and WebSocket port", envvar="WRENCH_PORT")] = 8000,
    grpc_port: Annotated[int, typer.Option(help="gRPC port (0: no gRPC server)", envvar="WRENCH_GRPC_PORT")] = 50051,
    stream_port: Annotated[int, typer.Option(help="lean WebSocket stream port: the same /v1/robots/{robot}/stream "
                                                  "at a lower cost per sample (0: none; e.g. 8001)",
                                             envvar="WRENCH_STREAM_PORT")] = 0,
    registry: Annotated[Path | None, typer.Option(help="bundle registry directory (default: WRENCH_REGISTRY, "
                                                       "else the repo's models/)")] = None,
    log_level: Annotated[str, typer.Option(help="uvicorn log level")] = "info",
    access_log: Annotated[bool, typer.Option(help="log every HTTP request (costs latency; metrics count them)")]
    = False,
) -> None:
    """Serve wrench estimates: HTTP under /v1, WebSocket streams, gRPC, /metrics (one worker; scale by replicas)."""
    import uvicorn

    from service.api.app import create_app
    from service.api.settings import Settings

    overrides: dict[str, object] = {"grpc_port": grpc_port or None, "grpc_host": host,
                                    "stream_port": stream_port or None, "stream_host": host}
    if registry is not None:
        overrides["registry"] = registry
    settings = Settings(**overrides)  # type: ignore[arg-type]
    tls = tls_options(settings)  # checked, like the ports, before anything starts
    if stream_port and stream_port in (port, grpc_port):
        _fail(f"--stream-port {stream_port} is also the {'HTTP' if stream_port == port else 'gRPC'} port: "
              "give the lean stream a port of its own (or 0 for none)")
    check_port_free(host, port, "--port (or WRENCH_PORT)")
    if grpc_port:
        check_port_free(host, grpc_port, "--grpc-port (or WRENCH_GRPC_PORT), or 0 for no gRPC server")
    if stream_port:
        check_port_free(host, stream_port, "--stream-port (or WRENCH_STREAM_PORT), or 0 for no lean stream")
    app = create_app(settings)
    scheme = "https" if tls else "http"
    base = f"{scheme}://{host}:{port}"
    typer.echo(f"wrench service on {base}\n  docs:    {base}/docs\n  metrics: {base}/metrics\n  ready:   {base}/readyz"
               + (f"\n  gRPC:    {host}:{grpc_port}{' (TLS)' if tls else ''}" if grpc_port else "")
               + (f"\n  stream:  {'wss' if tls else 'ws'}://{host}:{stream_port}/v1/robots/{{robot}}/stream (lean)"
                  if stream_port else ""))
    ws = {**UVICORN, "ws_max_size": settings.max_frame_bytes}
    uvicorn.run(app, host=host, port=port, workers=1, **ws, **tls, log_level=log_level, access_log=access_log)


def _fail(message: str) -> None:
    typer.echo(message, err=True)
    raise typer.Exit(2)


def tls_options(settings: Any) -> dict[str, Any]:
    """uvicorn's ssl options from the settings ({} without a certificate); a missing file is a one-line error."""
    import ssl

    cert, key, ca = settings.tls_certfile, settings.tls_keyfile, settings.tls_client_ca
    if cert is None and key is None:
        if ca is not None:
            _fail("WRENCH_TLS_CLIENT_CA needs WRENCH_TLS_CERTFILE and WRENCH_TLS_KEYFILE (the server's own pair)")
        return {}
    if cert is None or key is None:
        _fail("TLS needs both WRENCH_TLS_CERTFILE and WRENCH_TLS_KEYFILE (PEM files); set both or neither")
    for what, path in (("WRENCH_TLS_CERTFILE", cert), ("WRENCH_TLS_KEYFILE", key), ("WRENCH_TLS_CLIENT_CA", ca)):
        if path is not None and not Path(path).is_file():
            _fail(f"{what}={path}: no such file; point it at a PEM file")
    out: dict[str, Any] = {"ssl_certfile": str(cert), "ssl_keyfile": str(key)}
    if ca is not None:
        out |= {"ssl_ca_certs": str(ca), "ssl_cert_reqs": ssl.CERT_REQUIRED}
    return out


def check_port_free(host: str, port: int, fix: str) -> None:
    """Refuse a port another process is listening on, before any banner or start-up (one line, exit 2)."""
    import socket

    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            _fail(f"cannot listen on {host}:{port} ({exc.strerror or exc}): is an earlier `wrench serve` running? "
                  f"Choose another port with {fix}")
