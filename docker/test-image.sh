#!/usr/bin/env bash
# Builds the container image from the unmodified docker/Dockerfile with Podman,
# offline (the base image debian:bookworm-slim is made locally by debootstrap
# from this machine's apt sources when it is missing), then proves it:
#   1. the image: non-root user, OpenBLAS behind LibTorch, every binary
#      starts, the HEALTHCHECK is there;
#   2. the default command (tokens from a mounted secret) on a read-only root
#      with the model repository mounted read-only: the image's HEALTHCHECK
#      (gRPC health) passes, /healthz and /metrics answer, an episode is
#      scored from the host over 127.0.0.1 with build/client/reds-client,
#      calls without a token or with too small a scope are refused, the
#      lifecycle services are on; reds-mujoco-demo in the image renders and
#      streams a live episode; the server exits 0 on SIGTERM;
#   3. the Kubernetes arguments (docker/k8s/deployment.yaml): --data_root=
#      (lifecycle off), --score_threads=2; health and ScoreEpisode;
#   4. docker/compose.yaml with podman-compose: the client service streams a
#      recorded episode and the live service a simulated one to the server
#      service over the compose network; the host scores on the published port.
# Exits non-zero on any failure; prints the time of each phase.
#
# Usage (from anywhere in the project; needs the host build: scripts/build.sh):
#   docker/test-image.sh              # source = committed HEAD + this tree's docker/
#   docker/test-image.sh --worktree   # source = this working tree as it is
#   docker/test-image.sh --no-build   # test an existing $IMAGE (built or pulled)
# Environment: IMAGE (default localhost/reds-server:test), REDS_IMAGE_WORKDIR
# (default /tmp/reds-image-test: logs, model, context), PORT, KEEP_IMAGE=0 to
# remove the image at the end. Too slow for every CI run (20-25 min on 2 cores
# when the image is built anew, 1-2 min when Podman's layer cache has it):
# docs/DEPLOY.md says when it runs.
set -euo pipefail
proj=$(cd "$(dirname "$0")/.." && pwd)
if [ "$(id -u)" != "0" ]; then exec sudo -E bash "$0" "$@"; fi  # rootful Podman

SOURCE="head"
case "${1:-}" in
  "") ;;
  --worktree) SOURCE=worktree ;;
  --no-build) SOURCE=none ;;
  -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d'; exit 0 ;;
  *) echo "test-image: unknown flag $1" >&2; exit 2 ;;
esac
IMAGE=${IMAGE:-localhost/reds-server:test}
W=${REDS_IMAGE_WORKDIR:-/tmp/reds-image-test}
PORT=${PORT:-$((20000 + RANDOM % 20000))}
MPORT=$((PORT + 1)); KPORT=$((PORT + 2)); CPORT=$((PORT + 3)); CMPORT=$((PORT + 4))
BIN=$proj/${BUILD_DIR:-build}
CT=reds-image-test-$$          # container names, removed on exit
PROJECT=redsimagetest$$        # compose project
COMPOSE_FILE=$proj/docker/compose.yaml

t0=$(date +%s); tp=$t0
TIMES=()
phase() {  # phase NAME: records the time since the previous phase
  local now; now=$(date +%s); TIMES+=("$(printf '%-34s %5d s' "$1" $((now - tp)))"); tp=$now
}
print_times() {
  echo "test-image: timings"
  for t in "${TIMES[@]}"; do echo "  $t"; done
  echo "  $(printf '%-34s %5d s' total $(( $(date +%s) - t0 )))"
}
fail() {
  echo "test-image: FAIL: $*"
  print_times
  exit 1
}
log() { echo "== $*"; }

mkdir -p "$W"
compose_env() {
  env REDS_IMAGE="$IMAGE" REDS_MODELS="$W/models" REDS_EPISODES="$W/episodes" \
    REDS_EPISODE=ep_000000 REDS_MODEL=push REDS_TASK=push REDS_MAX_STEPS=20 \
    REDS_PORT="$CPORT" REDS_METRICS_PORT="$CMPORT" "$@"
}
compose_down() {  # the containers with their anonymous volumes, then the rest
  local svc
  for svc in client live server; do podman rm -f -v "${PROJECT}_${svc}_1" >/dev/null 2>&1 || true; done
  compose_env podman-compose -p "$PROJECT" -f "$COMPOSE_FILE" down -v >> "$W/compose.log" 2>&1 || true
  podman network rm "${PROJECT}_default" >/dev/null 2>&1 || true
}
cleanup() {
  for c in "$CT" "$CT-k8s"; do podman rm -f -v "$c" >/dev/null 2>&1 || true; done
  if [ -n "${COMPOSE_UP:-}" ]; then compose_down; fi
  if [ "${KEEP_IMAGE:-1}" = 0 ]; then podman rmi -f "$IMAGE" >/dev/null 2>&1 || true; fi
}
trap cleanup EXIT

# --- Tools ----------------------------------------------------------------
for b in sim/reds-sim model/reds client/reds-client; do  # the host build
  [ -x "$BIN/$b" ] || fail "no $BIN/$b: build the project first (scripts/build.sh)"
done
bash "$proj/scripts/install-deps.sh" --container-tools > "$W/install.log" 2>&1 \
  || fail "install-deps.sh --container-tools (log: $W/install.log)"
command -v podman-compose >/dev/null \
  || fail "podman-compose is not installed (it belongs in CONTAINER_TOOLS of scripts/install-deps.sh)"
# This kind of VM needs runc (crun fails on its hybrid cgroups) and ulimits no
# higher than the host's (../shared/DEPS.md).
cat > "$W/containers.conf" <<'CONF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]
[engine]
runtime = "runc"
CONF
export CONTAINERS_CONF=$W/containers.conf
# Short-lived containers run without the image's health check: Podman
# schedules health checks through systemd timers and, without systemd, logs
# an error for every container that has one. The long-running servers keep it
# (their podman messages go to $W/podman.log) and `podman healthcheck run`
# runs it on demand.
HC=(--no-healthcheck)
phase "tools"

# --- Base image -------------------------------------------------------------
# An unmodified `FROM debian:bookworm-slim` resolves to a local image:
# debootstrap minbase with this machine's apt sources (so RUN apt-get reaches
# the same mirror; the mirror is read at run time, never written into the
# project), the same recipe as scripts/check-fresh-machine.sh, whose image is
# reused when it exists.
BASE=docker.io/library/debian:bookworm-slim
if [ "$SOURCE" != none ] && ! podman image exists "$BASE"; then
  if podman image exists localhost/reds-debian:bookworm-minbase; then
    log "base image: tagging localhost/reds-debian:bookworm-minbase as $BASE"
    podman tag localhost/reds-debian:bookworm-minbase "$BASE"
  else
    sources=/etc/apt/sources.list.d/debian.sources
    mirror=$(sed -n 's/^URIs: *//p' "$sources" 2>/dev/null | head -n1)
    [ -n "$mirror" ] || mirror=$(awk '$1 == "deb" {print $2; exit}' /etc/apt/sources.list 2>/dev/null || true)
    [ -n "$mirror" ] || fail "no Debian mirror configured on this machine"
    log "base image: debootstrap minbase bookworm"
    rm -rf "$W/rootfs"
    debootstrap --variant=minbase bookworm "$W/rootfs" "$mirror" > "$W/debootstrap.log" 2>&1 \
      || fail "debootstrap (log: $W/debootstrap.log)"
    rm -f "$W/rootfs/etc/apt/sources.list"
    if [ -f "$sources" ]; then cp "$sources" "$W/rootfs/etc/apt/sources.list.d/"
    else cp /etc/apt/sources.list "$W/rootfs/etc/apt/sources.list"; fi
    find "$W/rootfs/var/cache/apt/archives" -name '*.deb' -delete
    rm -rf "$W/rootfs/var/lib/apt/lists/"*
    tar -C "$W/rootfs" -c . | podman import - localhost/debian:bookworm-slim > /dev/null
    rm -rf "$W/rootfs"
    podman tag localhost/debian:bookworm-slim "$BASE"
  fi
fi
probe=$BASE
if [ "$SOURCE" = none ]; then probe=$IMAGE; fi
podman run --rm "${HC[@]}" --network=host --entrypoint true "$probe" > "$W/runtime.log" 2>&1 \
  || fail "the container runtime cannot start a container (log: $W/runtime.log)"
phase "base image"

# --- Build ------------------------------------------------------------------
BUILD_S=-
if [ "$SOURCE" = none ]; then
  podman image exists "$IMAGE" || fail "--no-build: no image $IMAGE"
  desc="existing image $IMAGE"
else
  if [ "$SOURCE" = head ]; then
    # Committed sources (other work in progress stays out), with this tree's
    # docker/ so the Dockerfile under test is the one here.
    ctx=$W/context
    rm -rf "$ctx"; mkdir -p "$ctx"
    git -C "$proj" archive HEAD | tar -x -C "$ctx"
    rm -rf "$ctx/docker"; cp -a "$proj/docker" "$ctx/docker"
    desc="HEAD $(git -C "$proj" rev-parse --short HEAD) + working docker/"
  else
    ctx=$proj
    desc="working tree"
  fi
  log "building $IMAGE from $desc (log: $W/build.log)"
  bstart=$(date +%s)
  podman build --pull=never --format docker --network=host -f "$ctx/docker/Dockerfile" \
    -t "$IMAGE" "$ctx" > "$W/build.log" 2>&1 \
    || { tail -n 30 "$W/build.log"; fail "podman build (log: $W/build.log)"; }
  BUILD_S=$(( $(date +%s) - bstart ))
fi
SIZE=$(podman image inspect "$IMAGE" --format '{{.Size}}')
echo "image $IMAGE: $((SIZE / 1000000)) MB (build: $BUILD_S s)"
phase "image build"

# --- The image itself -------------------------------------------------------
log "image: user, BLAS, binaries, HEALTHCHECK"
uid=$(podman run --rm "${HC[@]}" --entrypoint id "$IMAGE" -u)
[ "$uid" = 10001 ] || fail "the image runs as uid $uid, not 10001"
blas=$(podman run --rm "${HC[@]}" --entrypoint readlink "$IMAGE" -f /usr/lib/x86_64-linux-gnu/libblas.so.3)
case "$blas" in *openblas*) ;; *) fail "LibTorch's BLAS is $blas, not OpenBLAS" ;; esac
for b in reds-server reds-client reds reds-mujoco-demo; do
  podman run --rm "${HC[@]}" --entrypoint "$b" "$IMAGE" --help > /dev/null 2>&1 \
    || [ $? -eq 1 ] || fail "$b does not start in the image"  # absl --help exits 1
done
hc=$(podman image inspect "$IMAGE" --format '{{.HealthCheck.Test}}')
grep -qF "reds-client health" <<< "$hc" || fail "the image has no HEALTHCHECK (built without --format docker?)"
phase "image checks"

# --- Tiny model and episodes (host build) -----------------------------------
log "a tiny model: 3 push episodes, 2 training steps"
rm -rf "$W/models" "$W/episodes"
"$BIN/sim/reds-sim" generate --task push --policy expert --seed 1 --episodes 3 --max_steps 40 \
  --cameras front --out "$W/episodes" > "$W/model.log" 2>&1 || fail "reds-sim generate (log: $W/model.log)"
OMP_NUM_THREADS=1 "$BIN/model/reds" train --data "$W/episodes" --out "$W/models/push/1" \
  --preset quick --steps 2 --threads 1 >> "$W/model.log" 2>&1 || fail "reds train (log: $W/model.log)"
chmod -R a+rX "$W/models" "$W/episodes"
# Two callers: a score token (robots) and an admin token (ops); the digests
# come from the image itself (reds-server --hash_token prints and exits).
TOKEN=$(head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n')
ADMIN_TOKEN=$(head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n')
printf '%s\n' "$TOKEN" > "$W/token"; printf '%s\n' "$ADMIN_TOKEN" > "$W/admin.token"
chmod 600 "$W/token" "$W/admin.token"
{
  echo "robots score $(podman run --rm "${HC[@]}" "$IMAGE" --hash_token "$TOKEN")"
  echo "ops admin $(podman run --rm "${HC[@]}" "$IMAGE" --hash_token "$ADMIN_TOKEN")"
} > "$W/tokens.txt"
chmod 644 "$W/tokens.txt"
phase "tiny model"

# wait_healthy CONTAINER PORT: until the image's HEALTHCHECK (gRPC health
# inside the container) passes, then gRPC health from the host on PORT.
wait_healthy() {
  local c=$1 port=$2 _
  for _ in $(seq 1 120); do
    if podman healthcheck run "$c" > /dev/null 2>&1; then
      "$BIN/client/reds-client" health --server "127.0.0.1:$port" --deadline_ms 3000 > /dev/null \
        || fail "gRPC health from the host on 127.0.0.1:$port (it needs no token)"
      return 0
    fi
    [ "$(podman inspect -f '{{.State.Running}}' "$c" 2>/dev/null)" = true ] || {
      podman logs "$c" 2>&1 | tail -n 20; fail "container $c exited"; }
    sleep 0.5
  done
  podman logs "$c" 2>&1 | tail -n 20; fail "container $c not healthy after 60 s"
}

# rpc_fails CODE LOG ARGS...: reds-client ARGS must fail with gRPC code CODE.
rpc_fails() {
  local code=$1 log=$2 rc=0; shift 2
  "$BIN/client/reds-client" "$@" > "$log" 2>&1 || rc=$?
  if [ "$rc" != 1 ] || ! grep -q "$code" "$log"; then
    fail "reds-client $* did not fail with $code (rc $rc: $(tail -n 2 "$log"))"
  fi
}

# http_get PORT PATH: a plain HTTP/1.0 GET on 127.0.0.1 (no curl needed).
http_get() {
  exec 3<>"/dev/tcp/127.0.0.1/$1" || return 1
  printf 'GET %s HTTP/1.0\r\nConnection: close\r\n\r\n' "$2" >&3
  cat <&3
  exec 3>&-
}

# --- 2. Default command: tokens, read-only root and repository --------------
log "run: default command (tokens), --read-only, models read-only"
podman run -d --name "$CT" --read-only \
  -p "127.0.0.1:$PORT:50051" -p "127.0.0.1:$MPORT:9464" \
  -v "$W/models:/models:ro" -v "$W/tokens.txt:/run/secrets/reds-tokens:ro" \
  "$IMAGE" > /dev/null 2>> "$W/podman.log" || fail "podman run (log: $W/podman.log)"
wait_healthy "$CT" "$PORT"
phase "start to healthy (tokens)"
resp=$(http_get "$MPORT" /healthz) || fail "/healthz: no answer on 127.0.0.1:$MPORT"
case "$resp" in "HTTP/1.1 200"*) ;; *) fail "/healthz is not 200: $(head -n1 <<< "$resp")" ;; esac
resp=$(http_get "$MPORT" /metrics) || fail "/metrics: no answer"
grep -qF 'reds_model_versions{model="push",state="ready"} 1' <<< "$resp" \
  || fail "/metrics does not show the model ready"
log "score ep_000000 from the host over 127.0.0.1:$PORT"
"$BIN/client/reds-client" score --server "127.0.0.1:$PORT" --token_file "$W/token" \
  --model push --episode "$W/episodes/ep_000000" > "$W/score.log" 2>&1 \
  || { tail -n 5 "$W/score.log"; fail "reds-client score through the container"; }
tail -n 2 "$W/score.log"
grep -Eq '^summary: steps [1-9]' "$W/score.log" || fail "no summary in $W/score.log"
rpc_fails UNAUTHENTICATED "$W/noauth.log" list --server "127.0.0.1:$PORT" --deadline_ms 3000
rpc_fails PERMISSION_DENIED "$W/scope.log" datasets --server "127.0.0.1:$PORT" \
  --token_file "$W/token" --deadline_ms 3000
"$BIN/client/reds-client" datasets --server "127.0.0.1:$PORT" --token_file "$W/admin.token" \
  --deadline_ms 3000 > "$W/datasets.log" 2>&1 \
  || fail "lifecycle services (--data_root=/data): $(tail -n 2 "$W/datasets.log")"
phase "score + checks (tokens)"
log "reds-mujoco-demo in the image: a live push episode (20 steps) to 127.0.0.1:$PORT"
rm -rf "$W/live"; mkdir -p "$W/live"; chown 10001:10001 "$W/live"
podman run --rm "${HC[@]}" --network=host -e REDS_TOKEN="$TOKEN" -v "$W/live:/out" \
  --entrypoint reds-mujoco-demo "$IMAGE" --server "127.0.0.1:$PORT" --model push --task push \
  --max_steps 20 --quiet --out /out > "$W/live.log" 2>&1 \
  || { tail -n 5 "$W/live.log"; fail "reds-mujoco-demo in the image (log: $W/live.log)"; }
tail -n 3 "$W/live.log"
for f in steps.csv reward.png episode.mp4; do
  [ -s "$W/live/$f" ] || fail "reds-mujoco-demo wrote no $f"
done
phase "live MuJoCo client"
log "graceful stop (SIGTERM)"
podman stop -t 30 "$CT" > /dev/null 2>> "$W/podman.log"
code=$(podman inspect -f '{{.State.ExitCode}}' "$CT")
[ "$code" = 0 ] || { podman logs "$CT" 2>&1 | tail -n 20; fail "reds-server exited $code on SIGTERM"; }
podman rm -v "$CT" > /dev/null 2>> "$W/podman.log"
phase "stop"

# --- 3. The Kubernetes arguments ---------------------------------------------
log "run: the arguments of docker/k8s/deployment.yaml"
podman run -d --name "$CT-k8s" --read-only -p "127.0.0.1:$KPORT:50051" \
  -v "$W/models:/models:ro" -v "$W/tokens.txt:/etc/reds/tokens/tokens.txt:ro" \
  "$IMAGE" --tokens=/etc/reds/tokens/tokens.txt --data_root= --score_threads=2 --grace_period=10s \
  > /dev/null 2>> "$W/podman.log" || fail "podman run (log: $W/podman.log)"
wait_healthy "$CT-k8s" "$KPORT"
out=$("$BIN/client/reds-client" list --server "127.0.0.1:$KPORT" --token_file "$W/token" \
  --deadline_ms 3000) || fail "k8s arguments: list"
grep -q READY <<< "$out" || fail "k8s arguments: push is not READY: $out"
"$BIN/client/reds-client" episode --server "127.0.0.1:$KPORT" --token_file "$W/token" \
  --model push --episode "$W/episodes/ep_000001" > "$W/episode.log" 2>&1 \
  || { tail -n 5 "$W/episode.log"; fail "k8s arguments: ScoreEpisode"; }
rpc_fails FAILED_PRECONDITION "$W/no-lifecycle.log" datasets --server "127.0.0.1:$KPORT" \
  --token_file "$W/admin.token" --deadline_ms 3000
podman rm -f -v "$CT-k8s" > /dev/null 2>> "$W/podman.log"
phase "k8s arguments"

# --- 4. Compose ---------------------------------------------------------------
log "compose: podman-compose up ($COMPOSE_FILE)"
COMPOSE_UP=1
compose_env podman-compose -p "$PROJECT" -f "$COMPOSE_FILE" up -d --no-build > "$W/compose.log" 2>&1 \
  || { tail -n 20 "$W/compose.log"; fail "podman-compose up"; }
server_c=${PROJECT}_server_1
wait_healthy "$server_c" "$CPORT"
for svc in client live; do
  c=${PROJECT}_${svc}_1
  code=$(timeout 180 podman wait "$c" 2>/dev/null || echo timeout)
  podman logs "$c" > "$W/compose-$svc.log" 2>&1 || true
  [ "$code" = 0 ] || { tail -n 20 "$W/compose-$svc.log"; podman logs "$server_c" 2>&1 | tail -n 10;
    fail "compose: the $svc service ended with $code (log: $W/compose-$svc.log)"; }
  tail -n 2 "$W/compose-$svc.log"
done
grep -q READY "$W/compose-client.log" || fail "compose: the client did not list push READY"
grep -Eq '^summary: steps [1-9]' "$W/compose-client.log" || fail "compose: no Score summary"
rm -rf "$W/compose-demo-out"
podman cp "${PROJECT}_live_1:/data/demo-out" "$W/compose-demo-out" \
  || fail "compose: no demo-out in the live service"
[ -s "$W/compose-demo-out/episode.mp4" ] || fail "compose: the live service wrote no episode.mp4"
"$BIN/client/reds-client" episode --server "127.0.0.1:$CPORT" --model push \
  --episode "$W/episodes/ep_000002" > "$W/compose-episode.log" 2>&1 \
  || fail "compose: ScoreEpisode from the host on the published port"
compose_down
COMPOSE_UP=
phase "compose"

echo "test-image: PASS ($desc; image build $BUILD_S s, $((SIZE / 1000000)) MB)"
print_times
