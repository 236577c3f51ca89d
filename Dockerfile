# cmd-planner: the planning service (HTTP API on 8000, viser 3D view on 8080).
#
#   docker build -t cmd-planner .
#   docker run --rm -p 8000:8000 -p 8080:8080 cmd-planner
#
# BASE must provide python3 (3.11) with the venv module; on hosts without a registry,
# deploy/container_check.sh builds a local Debian bookworm base and passes --build-arg BASE=...
ARG BASE=python:3.11-slim
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH \
    CMD_PLANNER_PORT=8000

WORKDIR /app

# pinocchio's wheel links the GCC OpenMP runtime (and its boost, libquadmath), which slim
# Debian images do not carry. Not version-pinned: the base's own release decides (a pin to
# one Debian point release breaks when the mirror drops it, or on another release).
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 libquadmath0 \
    && rm -rf /var/lib/apt/lists/*

# Dependencies first (from the lock file), so code changes do not reinstall them.
COPY requirements.lock ./
RUN python3 -m venv /opt/venv \
    && pip install --no-deps -r requirements.lock

COPY pyproject.toml README.md LICENSE ./
COPY planner_core ./planner_core
COPY server ./server
COPY web_assets ./web_assets
COPY robot_description ./robot_description
# Editable, so the package finds web_assets/ and robot_description/ next to it in /app.
# The import check fails the build, not the container's start, if a shared library is missing.
RUN pip install --no-deps -e . \
    && python3 -c "import pinocchio, casadi, clarabel, viser, planner_core, server.api, server.scene; planner_core.default_model()" \
    && useradd --system --uid 10001 --user-group --home-dir /nonexistent --shell /usr/sbin/nologin app

USER 10001:10001

EXPOSE 8000 8080

HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python3", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('CMD_PLANNER_PORT', '8000'), timeout=2).status != 200)"]

# Exec form: the server is PID 1 and gets SIGTERM directly (graceful drain, exit 0).
CMD ["cmd-planner", "serve", "--host", "0.0.0.0"]
