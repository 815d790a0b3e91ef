# syntax=docker/dockerfile:1
# lipsync service image: REST (8000) + gRPC (50051), headless OSMesa rendering, default clone inside.
#
#   docker build -f docker/Dockerfile -t lipsync:0.1.0 .        # from the repository root
#   docker run --rm -p 8000:8000 -p 50051:50051 lipsync:0.1.0
#
# Two stages: the builder makes a virtual environment (pip, wheels, caches stay behind); the runtime
# stage has only Python, the Mesa libraries pyrender needs and that environment, and runs as a
# non-root user. ffmpeg is the static binary that the imageio-ffmpeg wheel ships (MP4 + AAC), so no
# Debian ffmpeg (and its X/codec dependency tree) is installed.
#
# BASE is the image both stages start from: the official Python image by default, or any Debian
# bookworm image (one without Python gets Debian's python3, 3.11 in bookworm). Where no registry
# can be reached, .ci/image makes one from Debian's packages (debootstrap) and passes
# --build-arg BASE=local/debian:bookworm. A file build-ca.crt in the context (a CA bundle, for a
# network that intercepts TLS) is used by pip in the builder stage only; it never reaches the
# runtime image.

ARG BASE=python:3.11-slim-bookworm

FROM ${BASE} AS builder
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
# hadolint ignore=DL3008
RUN if ! command -v python3 >/dev/null; then \
      apt-get update && apt-get install -y --no-install-recommends python3 python3-venv \
      && rm -rf /var/lib/apt/lists/*; fi
RUN python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
# build-ca.crt* matches nothing in a plain checkout: then pip uses the base's own CA store.
COPY pyproject.toml README.md LICENSE constraints.txt build-ca.crt* ./
COPY service/ service/
COPY clients/ clients/
# A non-editable install of the locked versions (constraints.txt: what the test suite passed with; README,
# "Dependencies and the lock"): the runtime stage copies /opt/venv only, never /src.
RUN if [ -s build-ca.crt ]; then export PIP_CERT=/src/build-ca.crt; fi \
 && pip install -c constraints.txt --upgrade pip \
 && pip install -c constraints.txt . \
 && pip check \
 && python -c "import lipsync.api.http, lipsync.api.grpc, imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())"
# (pyrender is not imported here: its viewer loads libX11, which only the runtime stage's Mesa brings)
# The default clone, readable by the non-root user whatever the modes of the checkout it came from.
COPY models/jd3 /opt/lipsync/models/jd3
# The synthesis kernels compiled once here (what the service's start-up compiles): `lipsync serve`
# copies them into the empty NUMBA_CACHE_DIR of a fresh /tmp (LIPSYNC_NUMBA_SEED below).
RUN NUMBA_CACHE_DIR=/opt/lipsync/numba-cache python -c "from lipsync.clone import load_clone; \
from lipsync.api import wire; load_clone('/opt/lipsync/models/jd3').control.warm_up(); wire.warm_up()" \
 && chmod -R a+rX,go-w /opt/lipsync

FROM ${BASE} AS runtime
LABEL org.opencontainers.image.title="lipsync" \
      org.opencontainers.image.description="Lip-sync microservice: timed phonemes in, trajectories, boundaries and talking-face MP4 out" \
      org.opencontainers.image.licenses="MIT"
# OSMesa (software GL for pyrender), EGL, the Mesa drivers, libGL and libGLU (pyglet, which pyrender
# imports, loads both), and python3 where the base has none (the venv's interpreter is a link to the
# base's); nothing else. Versions are not pinned (DL3008): Debian's security archive drops
# superseded versions, so a pin breaks the build within weeks; the bookworm base fixes the release
# and a rebuild picks up security fixes.
# hadolint ignore=DL3008
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libgl1 libglu1-mesa \
 && if ! command -v python3 >/dev/null; then apt-get install -y --no-install-recommends python3; fi \
 && apt-get clean \
 && rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb
RUN groupadd --system --gid 10001 lipsync \
 && useradd --system --uid 10001 --gid lipsync --home-dir /home/lipsync --create-home \
      --shell /usr/sbin/nologin lipsync
COPY --from=builder /opt/venv /opt/venv
# The default clone; compose and k8s may mount another one read-only over this path. With a
# read-only root file system only /tmp is written (renders, caches: XDG_CACHE_HOME below).
COPY --from=builder /opt/lipsync /opt/lipsync
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYOPENGL_PLATFORM=osmesa \
    XDG_CACHE_HOME=/tmp/.cache \
    NUMBA_CACHE_DIR=/tmp/.cache/numba \
    LIPSYNC_NUMBA_SEED=/opt/lipsync/numba-cache \
    MPLCONFIGDIR=/tmp/.matplotlib \
    LIPSYNC_MODELS=/opt/lipsync/models \
    LIPSYNC_HOST=0.0.0.0 \
    LIPSYNC_PORT=8000 \
    LIPSYNC_GRPC_PORT=50051
WORKDIR /home/lipsync
USER 10001:10001
EXPOSE 8000 50051
# python is in the image and curl is not: a one-line urllib probe, exit 1 on any failure.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
  CMD ["python3", "-c", "import os, sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('LIPSYNC_PORT', '8000'), timeout=4).status == 200 else 1)"]
# Settings come from the LIPSYNC_* environment (lipsync.settings); `docker run IMAGE --workers 4` adds
# `lipsync serve` options.
ENTRYPOINT ["lipsync", "serve"]
