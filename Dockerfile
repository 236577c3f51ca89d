# cmd-planner: the planning service (HTTP API on 8000, viser 3D view on 8080).
#
#   docker build -t cmd-planner .
#   docker run --rm -p 8000:8000 -p 8080:8080 cmd-planner
#   docker run --rm -p 8000:8000 -v ./robots:/robots:ro cmd-planner --robot /robots/mine.params.json
#
# Arguments after the image name go to `cmd-planner serve`; CMD_PLANNER_ROBOTS=/robots/a.params.json:...
# names robots too. BASE must provide python3 (3.11) with the venv module; on hosts without a
# registry, deploy/container_check.sh builds a local Debian bookworm base and passes --build-arg BASE=...
ARG BASE=python:3.11-slim

# Build stage: the locked wheels and the planner's own wheel into a venv, then strip it.
# Binary wheels only: nothing is compiled here.
FROM ${BASE} AS build

ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /src
COPY requirements.lock ./
RUN python3 -m venv /opt/venv \
    && /opt/venv/bin/pip install --no-deps --only-binary=:all: -r requirements.lock

COPY pyproject.toml README.md LICENSE ./
COPY planner_core ./planner_core
COPY server ./server
COPY web_assets ./web_assets
COPY robot_description ./robot_description
COPY deploy/slim_venv.py ./
# A wheel, not an editable install: the package data ships inside it.
RUN /opt/venv/bin/pip wheel --no-deps --wheel-dir /wheels . \
    && /opt/venv/bin/pip install --no-deps /wheels/*.whl \
    && python3 slim_venv.py /opt/venv

# Runtime stage: the base, the shared libraries the wheels expect, the venv.
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    CMD_PLANNER_PORT=8000

# pinocchio's wheel links the GCC OpenMP runtime (and libquadmath), which slim Debian
# images do not carry. Not version-pinned: the base's own release decides (a pin to one
# Debian point release breaks when the mirror drops it, or on another release).
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 libquadmath0 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --user-group --home-dir /nonexistent --shell /usr/sbin/nologin app

COPY --from=build /opt/venv /opt/venv

# Fail the build, not the container's start, if the stripped venv lost something: every
# package imports, both shipped robots load, and a plan is certified.
RUN python3 -c "import pinocchio, casadi, clarabel, cvxpy, viser, yourdfpy, planner_core as pc, server.api, server.scene, robot_description; pc.RobotModel.load(params_path=robot_description.path('mini_cmd/mini_cmd.params.json')); r = pc.plan({'waypoints': [{'x': 0, 'y': 0, 'yaw': 0}, {'x': 1, 'y': 0.5}], 'limits': {'speed': 1, 'yaw_rate': 3, 'accel': 1.1, 'yaw_accel': 5.4}}); assert r.diagnostics.certified; r.to_json()"

WORKDIR /tmp
USER 10001:10001

EXPOSE 8000 8080

HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python3", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('CMD_PLANNER_PORT', '8000'), timeout=2).status != 200)"]

# Exec form: the server is PID 1 and gets SIGTERM directly (graceful drain, exit 0).
ENTRYPOINT ["cmd-planner", "serve", "--host", "0.0.0.0"]
CMD []
