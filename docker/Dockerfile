# syntax=docker/dockerfile:1
# graspd images, built from the repository root:
#   docker build -f docker/Dockerfile --target server -t graspd:server .   (the default target)
#   docker build -f docker/Dockerfile --target sim    -t graspd:sim .
# Without a Docker engine: scripts/containers.sh builds both with podman on a Debian base
# made by debootstrap (--build-arg PYTHON_IMAGE=localhost/debian-py:bookworm).
#
# server: python:3.11-slim + a virtualenv with what the server imports and nothing else
#         (numpy, scipy, open3d-cpu without its notebook/web visualiser requirements,
#         onnxruntime, FastAPI, grpcio: no torch, no compilers, no dev/sim extras),
#         the bundled models folder, a non-root user.
# sim:    the same plus the sim extra (pybullet, Baxter URDF, YCB meshes) for
#         `graspd bench sim` against the balancer.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm

# ---- build: a virtualenv with graspd and its serving dependencies ----
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
RUN python -m venv /opt/graspd
COPY pyproject.toml README.md ./
COPY docker/serving_deps.py ./docker/
# open3d without its own requirements (dash, plotly, flask, ipywidgets, nbformat: visualisers the
# server never imports, ~110 MB), then pyproject's other dependencies, then graspd itself.
RUN /opt/graspd/bin/pip install --no-cache-dir --no-deps "$(python docker/serving_deps.py open3d)" \
    && python docker/serving_deps.py requirements > /tmp/requirements.txt \
    && /opt/graspd/bin/pip install --no-cache-dir -r /tmp/requirements.txt \
    && /opt/graspd/bin/python docker/serving_deps.py trim-open3d
COPY service ./service
COPY client ./client
COPY models ./models
# Test suites inside the wheels (scipy, numpy, ...) and the installers are never run in the image.
RUN /opt/graspd/bin/pip install --no-cache-dir . --no-deps \
    && /opt/graspd/bin/pip uninstall --yes pip setuptools \
    && find /opt/graspd -depth -type d \( -name tests -o -name __pycache__ \) -path '*/site-packages/*' -exec rm -rf {} +
# The browser viewer's files (GET /viewer) are no package data, so the wheel lacks them: copied beside the
# installed package, where service/serving/rest/viewer.py looks. Its vendor/ folder (three.js and its licence)
# is what scripts/vendor_three.sh left in the checkout: git-ignored but in the build context. Without it the
# image builds all the same and its /viewer answers 503, saying so.
RUN purelib="$(/opt/graspd/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" \
    && cp -r service/serving/viewer "$purelib/service/serving/" \
    && { [ -f service/serving/viewer/vendor/three.module.js ] \
      || echo "warning: three.js not vendored (run scripts/vendor_three.sh first): /viewer will answer 503"; }

# ---- build-sim: the same virtualenv plus the sim extra ----
FROM build AS build-sim
# pybullet only as a wheel: building it from source would take most of an hour on two cores.
RUN /opt/graspd/bin/python -m ensurepip \
    && python docker/serving_deps.py requirements sim > /tmp/sim-requirements.txt \
    && /opt/graspd/bin/python -m pip install --no-cache-dir --only-binary pybullet -r /tmp/sim-requirements.txt

# ---- runtime base: the Debian libraries open3d links against, a non-root user ----
FROM ${PYTHON_IMAGE} AS runtime
# libOpen3D is linked against libEGL.so.1 and libGL.so.1 (libglvnd's dispatch libraries), which
# only look for a vendor driver when a GL context is made; the server never makes one, so the
# dispatchers go in without Mesa (libgl1-mesa-dri, LLVM and what they pull in, ~200 MB): downloaded and installed
# with their vendor dependency left unmet on purpose.
WORKDIR /tmp/debs
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libusb-1.0-0 libgomp1 libglvnd0 libx11-6 \
    && apt-get download libegl1 libgl1 libglx0 \
    && dpkg --force-depends --install ./*.deb \
    && rm -rf /tmp/debs /var/lib/apt/lists/* /var/cache/apt/*.bin /usr/share/doc/* /usr/share/man/* \
    && groupadd --system --gid 10001 graspd \
    && useradd --system --uid 10001 --gid graspd --home-dir /app --shell /usr/sbin/nologin graspd
ENV PATH=/opt/graspd/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    GRASPD_HOST=0.0.0.0 \
    GRASPD_HTTP_PORT=8000 \
    GRASPD_GRPC_PORT=50051 \
    GRASPD_LOG_FORMAT=json \
    GRASPD_MODELS_DIR=/app/models \
    NUMBA_CACHE_DIR=/tmp/numba
WORKDIR /app

# ---- sim: the Baxter simulation client ----
FROM runtime AS sim
COPY --from=build-sim /opt/graspd /opt/graspd
COPY --chown=10001:10001 models /app/models
# The sim's URDF and mesh cache: /tmp is the one writable place (tmpfs in compose).
ENV GRASPD_SIM_CACHE=/tmp/graspd-sim MPLCONFIGDIR=/tmp/matplotlib
USER 10001:10001
RUN python -c "import pybullet, client.sim.benchmark" && graspd --version
ENTRYPOINT ["graspd", "bench", "sim"]
CMD ["--help"]

# ---- server (default target) ----
FROM runtime AS server
COPY --from=build /opt/graspd /opt/graspd
COPY --chown=10001:10001 models /app/models
# The compiled kernels, made once here: each replica copies them into its tmpfs at start
# (service/serving/compile_cache.py) instead of compiling them (4-8 s on two cores).
ENV GRASPD_COMPILE_CACHE=/opt/graspd/compile-cache
RUN NUMBA_CACHE_DIR="$GRASPD_COMPILE_CACHE" python -m service.serving.compile_cache --models-dir /app/models
USER 10001:10001
# Fails the build if a library open3d or onnxruntime links against is missing, or the trim went too far.
RUN python -c "import open3d, onnxruntime, service.serving.cli, service.pipeline.run" && graspd --version
EXPOSE 8000 50051
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:%s/readyz' % os.environ.get('GRASPD_HTTP_PORT', '8000'), timeout=2).status == 200 else 1)"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["graspd", "serve"]
