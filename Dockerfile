# syntax=docker/dockerfile:1
# The estimation service: `docker build -t wrench .` then
#   docker run --rm -p 127.0.0.1:8000:8000 -p 127.0.0.1:8001:8001 -p 127.0.0.1:50051:50051 wrench
# Runtime = the `serve` extra only (FastAPI, uvicorn, onnxruntime, Pinocchio, gRPC; no torch), a non-root user,
# one uvicorn worker per container (scale with replicas). The shipped bundles are baked in at /models; mount a
# registry volume over /models (read-only) to serve others. Without a registry to pull from, pass a local base:
#   --build-arg BASE_IMAGE=localhost/debian-base:bookworm (see scripts/container_smoke.sh).
# An optional build secret `ca` (a CA bundle) is used by pip when present and never stored in the image.
# The base pinned by digest (the multi-platform index of python:3.11.17-slim-bookworm, as recorded by the official
# images' docker-library/repo-info; deploy/README.md says how to check it and how to move to a newer one): the
# same bytes on every build, whatever the tag points to later.
ARG BASE_IMAGE=python:3.11.17-slim-bookworm@sha256:0a310eeecf4e1f5a0743f9a6520c90c88d089c903ca5fd283f501e3a805f5f89

FROM ${BASE_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 DEBIAN_FRONTEND=noninteractive
# hadolint ignore=DL3008
RUN if ! command -v python3 >/dev/null || ! python3 -c "import venv, ensurepip" 2>/dev/null; then \
      apt-get update && apt-get install -y --no-install-recommends python3 python3-venv ca-certificates \
      && rm -rf /var/lib/apt/lists/*; \
    fi \
    && python3 -m venv /opt/venv
WORKDIR /src
COPY pyproject.toml README.md ./
COPY service ./service
COPY clients ./clients
RUN --mount=type=secret,id=ca,required=false \
    if [ -s /run/secrets/ca ]; then export PIP_CERT=/run/secrets/ca; fi; \
    /opt/venv/bin/pip install --upgrade pip \
    && /opt/venv/bin/pip install ".[serve]" \
    && if /opt/venv/bin/python -c "import torch" 2>/dev/null; then echo "torch must not be in the runtime" >&2; exit 1; fi

FROM ${BASE_IMAGE} AS runtime
ENV DEBIAN_FRONTEND=noninteractive
# libgomp1: Pinocchio's OpenMP runtime (not in slim bases); python3 only where the base has none.
# hadolint ignore=DL3008,SC2086
RUN pkgs="libgomp1"; command -v python3 >/dev/null || pkgs="$pkgs python3"; \
    apt-get update && apt-get install -y --no-install-recommends $pkgs \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --uid 10001 --no-create-home --shell /usr/sbin/nologin wrench
COPY --from=build /opt/venv /opt/venv
COPY models /models
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    WRENCH_REGISTRY=/models \
    WRENCH_HOST=0.0.0.0 \
    WRENCH_PORT=8000 \
    WRENCH_GRPC_PORT=50051 \
    WRENCH_STREAM_PORT=8001
USER 10001
WORKDIR /tmp
EXPOSE 8000 8001 50051
HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python3", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('WRENCH_PORT', '8000') + '/healthz', timeout=2).status != 200)"]
# Host and ports come from WRENCH_HOST / WRENCH_PORT / WRENCH_GRPC_PORT (the healthcheck reads WRENCH_PORT too).
ENTRYPOINT ["python3", "-m", "service.api"]
