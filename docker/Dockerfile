# syntax=docker/dockerfile:1
# graspd images, built from the repository root:
#   docker build -f docker/Dockerfile --target server -t graspd:server .   (the default target)
#   docker build -f docker/Dockerfile --target sim    -t graspd:sim .
#
# server: python:3.11-slim + a virtualenv with the serving dependencies only
#         (numpy, scipy, open3d-cpu, onnxruntime, FastAPI, grpcio: no torch, no compilers,
#         no dev/sim extras), the bundled models folder, a non-root user.
# sim:    the same plus the sim extra (pybullet, Baxter URDF, YCB meshes) for
#         `graspd bench sim` against the balancer.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---- build: a virtualenv with graspd and its serving dependencies ----
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
RUN python -m venv /opt/graspd
COPY pyproject.toml README.md ./
COPY service ./service
COPY client ./client
COPY models ./models
RUN /opt/graspd/bin/pip install --no-cache-dir . \
    && find /opt/graspd -name '__pycache__' -prune -exec rm -rf {} + \
    && /opt/graspd/bin/graspd --version

# ---- build-sim: the same virtualenv plus the sim extra ----
FROM build AS build-sim
RUN /opt/graspd/bin/pip install --no-cache-dir ".[sim]"

# ---- runtime base: the one Debian library open3d needs, a non-root user ----
FROM ${PYTHON_IMAGE} AS runtime
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 graspd \
    && useradd --system --uid 10001 --gid graspd --home-dir /app --shell /usr/sbin/nologin graspd
ENV PATH=/opt/graspd/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    GRASPD_HOST=0.0.0.0 \
    GRASPD_HTTP_PORT=8000 \
    GRASPD_GRPC_PORT=50051 \
    GRASPD_LOG_FORMAT=json \
    GRASPD_MODELS_DIR=/app/models
WORKDIR /app

# ---- sim: the Baxter simulation client ----
FROM runtime AS sim
COPY --from=build-sim /opt/graspd /opt/graspd
COPY --chown=10001:10001 models /app/models
USER 10001:10001
ENTRYPOINT ["graspd", "bench", "sim"]
CMD ["--help"]

# ---- server (default target) ----
FROM runtime AS server
COPY --from=build /opt/graspd /opt/graspd
COPY --chown=10001:10001 models /app/models
USER 10001:10001
EXPOSE 8000 50051
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('GRASPD_HTTP_PORT', '8000'), timeout=2).status == 200 else 1)"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["graspd", "serve"]
