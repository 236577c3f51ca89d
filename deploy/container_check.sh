#!/usr/bin/env bash
# Build the image from the unchanged Dockerfile with Podman, check its size, run it with a
# robot mounted read-only, query /healthz, /v1/robots and /v1/plan from the host, stop it
# with SIGTERM and check that it exits 0.
#
# Podman without Docker or a registry: runc runtime, cgroupfs, a Debian bookworm base made
# with debootstrap (cached), the host's CA bundle for pip. Run as root on a Debian host:
#
#   deploy/container_check.sh            # whole flow; about 3-10 minutes the first time
#
# Environment:
#   CACHE_DIR   where the debootstrap tarball is cached   (default /var/cache/cmd-planner)
#   PORT        host port of the API for the check          (default 18000)
#   LOCK_FILE   a requirements.lock to use if the repo has none (default: none, then fail)
#   KEEP_IMAGE  1 keeps the built image                     (default 1)
#   FROM_COMMIT build from this commit (git archive) instead of the working tree
#   MAX_IMAGE_MB the largest image size that passes          (default 800)
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CACHE_DIR="${CACHE_DIR:-/var/cache/cmd-planner}"
PORT="${PORT:-18000}"
IMAGE="${IMAGE:-localhost/cmd-planner:check}"
MAX_IMAGE_MB="${MAX_IMAGE_MB:-800}"
# A slim base, as Debian's own bookworm-slim: no docs, man pages or locales, no apt lists.
BASE_MIN="localhost/bookworm-slim"
BASE_PY="localhost/bookworm-slim-py"
RUNTIME=(--runtime /usr/bin/runc)
CA=/etc/ssl/certs/ca-certificates.crt
NAME="cmd-planner-check-$$"

log() { printf '[container_check %s] %s\n' "$(date +%H:%M:%S)" "$*"; }
fail() { log "FAIL: $*"; exit 1; }

# 1. Tools and Podman configuration for this kernel.
for tool in podman runc debootstrap; do
  command -v "$tool" >/dev/null || fail "$tool is missing: apt-get install -y podman runc debootstrap"
done
if [ ! -f /etc/containers/containers.conf ]; then
  log "writing /etc/containers/containers.conf (cgroupfs, no default ulimits)"
  mkdir -p /etc/containers
  printf '[containers]\ndefault_ulimits = []\n[engine]\ncgroup_manager = "cgroupfs"\n' \
    > /etc/containers/containers.conf
fi

# 2. Base image: debootstrap minbase bookworm (cached tarball), plus python3 + venv.
mkdir -p "$CACHE_DIR"
TARBALL="$CACHE_DIR/bookworm-slim.tar"
if ! podman image exists "$BASE_MIN"; then
  if [ ! -s "$TARBALL" ]; then
    MIRROR="$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources 2>/dev/null || true)"
    MIRROR="${MIRROR:-http://deb.debian.org/debian}"
    ROOTFS="$(mktemp -d)"
    log "debootstrap bookworm from $MIRROR (2-4 minutes)"
    debootstrap --variant=minbase bookworm "$ROOTFS" "$MIRROR" >"$CACHE_DIR/debootstrap.log" 2>&1 \
      || fail "debootstrap failed, see $CACHE_DIR/debootstrap.log"
    mkdir -p "$ROOTFS/etc/dpkg/dpkg.cfg.d"
    printf 'path-exclude /usr/share/doc/*\npath-exclude /usr/share/man/*\npath-exclude /usr/share/locale/*\npath-include /usr/share/locale/locale.alias\n' \
      >"$ROOTFS/etc/dpkg/dpkg.cfg.d/docker-slim"
    # apt keeps no package caches in image layers (Debian's own images carry the same file).
    printf '%s\n' \
      'DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };' \
      'APT::Update::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };' \
      'Dir::Cache::pkgcache ""; Dir::Cache::srcpkgcache "";' >"$ROOTFS/etc/apt/apt.conf.d/docker-clean"
    rm -rf "$ROOTFS"/usr/share/doc/* "$ROOTFS"/usr/share/man/* "$ROOTFS"/var/lib/apt/lists/* \
      "$ROOTFS"/var/cache/apt/*.bin \
      "$ROOTFS"/var/cache/apt/archives/*.deb
    find "$ROOTFS/usr/share/locale" -mindepth 1 -maxdepth 1 ! -name locale.alias -exec rm -rf {} +
    tar -C "$ROOTFS" -c . >"$TARBALL.tmp" && mv "$TARBALL.tmp" "$TARBALL"
    rm -rf "$ROOTFS"
  fi
  log "importing $TARBALL as $BASE_MIN"
  podman import "$TARBALL" "$BASE_MIN" >/dev/null
fi
if ! podman image exists "$BASE_PY"; then
  log "building $BASE_PY (python3, python3-venv)"
  BASECTX="$(mktemp -d)"
  cat >"$BASECTX/Containerfile" <<EOF
FROM $BASE_MIN
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-venv ca-certificates \\
    && rm -rf /var/lib/apt/lists/*
EOF
  podman "${RUNTIME[@]}" build --network=host -t "$BASE_PY" "$BASECTX" >"$CACHE_DIR/base-build.log" 2>&1 \
    || { tail -30 "$CACHE_DIR/base-build.log"; fail "base image build failed"; }
  rm -rf "$BASECTX"
fi

# 3. Build context: the repository's tracked and untracked-but-not-ignored files.
CTX="$(mktemp -d)"
cleanup() {
  podman "${RUNTIME[@]}" rm -f "$NAME" >/dev/null 2>&1 || true
  rm -rf "$CTX"
  if [ "${KEEP_IMAGE:-1}" != 1 ]; then podman rmi -f "$IMAGE" >/dev/null 2>&1 || true; fi
}
trap cleanup EXIT
if [ -n "${FROM_COMMIT:-}" ]; then
  log "build context: git archive $FROM_COMMIT ($(git -C "$REPO" rev-parse --short "$FROM_COMMIT"))"
  git -C "$REPO" archive "$FROM_COMMIT" | tar -C "$CTX" -x
else
  (cd "$REPO" && git ls-files -co --exclude-standard -z | tar --null -T - -c) | tar -C "$CTX" -x
fi
if [ ! -f "$CTX/requirements.lock" ]; then
  [ -n "${LOCK_FILE:-}" ] && [ -f "$LOCK_FILE" ] || fail "requirements.lock is missing (set LOCK_FILE=...)"
  log "using LOCK_FILE=$LOCK_FILE as requirements.lock"
  cp "$LOCK_FILE" "$CTX/requirements.lock"
fi

log "building $IMAGE from the unchanged Dockerfile (--build-arg BASE=$BASE_PY)"
t0=$(date +%s)
podman "${RUNTIME[@]}" build --format docker --network=host \
  -v "$CA:/run/host-ca.crt:ro" --env PIP_CERT=/run/host-ca.crt \
  --build-arg BASE="$BASE_PY" -t "$IMAGE" -f "$CTX/Dockerfile" "$CTX" >"$CACHE_DIR/build.log" 2>&1 \
  || { tail -40 "$CACHE_DIR/build.log"; fail "image build failed (log: $CACHE_DIR/build.log)"; }
grep -E '^(\[[0-9]+/[0-9]+\] )?STEP [0-9]+/|^slim_venv:' "$CACHE_DIR/build.log" | cut -c1-200 | sed 's/^/    /' || true
size=$(podman image inspect "$IMAGE" --format '{{.Size}}')
log "image built in $(( $(date +%s) - t0 )) s; size $size bytes ($(( size / 1000000 )) MB; limit $MAX_IMAGE_MB MB)"
log "base $BASE_PY: $(podman image inspect "$BASE_PY" --format '{{.Size}}') bytes"
[ "$size" -le $(( MAX_IMAGE_MB * 1000000 )) ] || fail "image is $(( size / 1000000 )) MB, over $MAX_IMAGE_MB MB"
log "image user: $(podman image inspect "$IMAGE" --format '{{.Config.User}}'); entrypoint: $(podman image inspect "$IMAGE" --format '{{.Config.Entrypoint}}')"

# 4. Run it (host network; the port is moved off 8000 so it cannot collide with a dev server),
# with a robot that is not in the image's defaults mounted read-only: the shipped mini_cmd,
# renamed, copied to a folder of its own, meshes included.
ROBOTS="$CTX/robots"
mkdir -p "$ROBOTS"
cp -r "$CTX/robot_description/mini_cmd" "$ROBOTS/mini_cmd"
python3 - "$ROBOTS/mini_cmd/mini_cmd.params.json" <<'PY'
import json, pathlib, sys
p = pathlib.Path(sys.argv[1])
d = json.loads(p.read_text())
d["name"] = "mounted_mini"
p.with_name("mine.params.json").write_text(json.dumps(d, indent=2))
p.unlink()
PY
sed -i 's/<robot name="[^"]*"/<robot name="mounted_mini"/' "$ROBOTS/mini_cmd/mini_cmd.urdf"
chmod -R a+rX "$ROBOTS"
log "running $IMAGE on 127.0.0.1:$PORT with $ROBOTS mounted at /robots:ro"
podman "${RUNTIME[@]}" run -d --name "$NAME" --network=host -e CMD_PLANNER_PORT="$PORT" \
  -v "$ROBOTS:/robots:ro" "$IMAGE" \
  --viser-port 0 --workers 2 --robot /robots/mini_cmd/mine.params.json >/dev/null
BASEURL="http://127.0.0.1:$PORT"
ready=0
for _ in $(seq 1 120); do
  if curl -fsS "$BASEURL/readyz" >/dev/null 2>&1; then ready=1; break; fi
  [ "$(podman inspect "$NAME" --format '{{.State.Running}}')" = true ] \
    || { podman logs "$NAME" 2>&1 | grep -v systemd | tail -20; fail "the container exited before it was ready"; }
  sleep 1
done
[ "$ready" = 1 ] || { podman logs "$NAME" | tail -20; fail "not ready after 120 s"; }
log "GET /healthz -> $(curl -fsS "$BASEURL/healthz")"
# Podman cannot schedule HEALTHCHECK timers without systemd; run the image's check once.
if podman "${RUNTIME[@]}" healthcheck run "$NAME" >/dev/null 2>&1; then
  log "HEALTHCHECK (the image's own command) -> healthy"
else
  fail "the image's HEALTHCHECK command failed"
fi
log "GET /readyz  -> $(curl -fsS "$BASEURL/readyz")"
robots=$(curl -fsS "$BASEURL/v1/robots") || fail "GET /v1/robots failed"
names=$(python3 -c "import json,sys; d=json.loads(sys.argv[1]); r=d.get('robots', d); print(' '.join(x['name'] for x in r))" "$robots")
log "GET /v1/robots -> $names"
case " $names " in *" mounted_mini "*) ;; *) fail "the mounted robot is not served" ;; esac
MREQ='{"robot":"mounted_mini","waypoints":[{"x":0,"y":0,"yaw":0},{"x":0.5,"y":0.2}],"limits":{"speed":0.5,"yaw_rate":2,"accel":0.8,"yaw_accel":3}}'
mcode=$(curl -sS -o "$CTX/mplan.json" -w '%{http_code}' -H 'Content-Type: application/json' \
  --data "$MREQ" "$BASEURL/v1/plan")
msummary=$(python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print({k: d.get(k) for k in ('robot','duration','type','detail')})" "$CTX/mplan.json" 2>&1 || true)
log "POST /v1/plan (mounted robot) -> HTTP $mcode $msummary"
[ "$mcode" = 200 ] || fail "POST /v1/plan for the mounted robot returned $mcode"
REQ='{"waypoints":[{"x":0,"y":0,"yaw":0},{"x":0.8,"y":0,"yaw":1.5707963267948966},{"x":1.2,"y":0,"yaw":1.5707963267948966},{"x":2,"y":0,"yaw":3.141592653589793}],"limits":{"speed":1,"yaw_rate":6,"accel":1.1,"yaw_accel":5.4}}'
code=$(curl -sS -o "$CTX/plan.json" -w '%{http_code}' -H 'Content-Type: application/json' \
  --data "$REQ" "$BASEURL/v1/plan")
summary=$(python3 -c "import json,sys; d=json.load(open(sys.argv[1])); print({k: d.get(k) for k in ('status','duration','waypoint_times','type','detail')})" "$CTX/plan.json" 2>&1 || true)
log "POST /v1/plan (narrow gap) -> HTTP $code $summary"
[ "$code" = 200 ] || fail "POST /v1/plan returned $code"

# 5. A solve in flight while SIGTERM arrives must complete; the container must exit 0.
curl -sS -o "$CTX/inflight.json" -w '%{http_code}' -H 'Content-Type: application/json' \
  --data "$REQ" "$BASEURL/v1/plan" >"$CTX/inflight.code" &
CURL_PID=$!
sleep 0.05
log "podman stop (SIGTERM)"
t1=$(date +%s.%N)
podman "${RUNTIME[@]}" stop -t 30 "$NAME" >/dev/null
wait "$CURL_PID" || true
t2=$(date +%s.%N)
exit_code=$(podman inspect "$NAME" --format '{{.State.ExitCode}}')
log "request in flight at SIGTERM -> HTTP $(cat "$CTX/inflight.code")"
log "stopped in $(python3 -c "print(round($t2 - $t1, 2))") s; exit code $exit_code"
podman logs "$NAME" 2>&1 | grep -E '"event":"(listening|draining|stopped)"' | sed 's/^/    log: /' || true
[ "$exit_code" = 0 ] || fail "exit code $exit_code after SIGTERM"
log "PASS"
