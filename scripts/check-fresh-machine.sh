#!/usr/bin/env bash
# Runs one command (normally one of the README's) in a pristine Debian 12
# container, on a fresh clone of the committed HEAD, as a new user's machine
# would: a debootstrap "minbase" image made from this machine's own apt
# sources, plus only what a new user adds first (git, ca-certificates, sudo),
# as an unprivileged user with sudo. Nothing installed on this machine leaks in.
# Uncommitted changes are NOT tested: commit first.
#
# Usage (from anywhere in the project):
#   scripts/check-fresh-machine.sh 'bash scripts/demo.sh'
#   scripts/check-fresh-machine.sh --configure   # install-deps.sh + CMake configure (what CI runs)
# Prints PASS/FAIL with the time taken; exit status 0 on PASS, 1 on FAIL, 2 when
# the container runtime itself cannot run (not a verdict on the project).
# Environment: FRESH_WORKDIR (default /tmp/reds-fresh-machine) holds the clone,
# the log (FRESH_WORKDIR/log) and the containers.conf; the base image
# localhost/reds-debian:bookworm-minbase is kept for later runs
# (FRESH_REBUILD_BASE=1 makes it anew). FRESH_EXPORT="demo-out/report.md ..."
# copies those paths (relative to the project) out to FRESH_WORKDIR/export.
set -euo pipefail
proj=$(cd "$(dirname "$0")/.." && pwd)
if [ "${1:-}" = "--configure" ]; then
  cmd='bash scripts/install-deps.sh && cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo'
else
  cmd=${1:?usage: check-fresh-machine.sh COMMAND | --configure}
fi
W=${FRESH_WORKDIR:-/tmp/reds-fresh-machine}
IMAGE=localhost/reds-debian:bookworm-minbase
mkdir -p "$W"

SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
# The container tools come from the project's one list of packages.
bash "$proj/scripts/install-deps.sh" --container-tools >/dev/null

# This kind of VM needs runc (crun fails on its hybrid cgroups) and ulimits no
# higher than the host's.
cat > "$W/containers.conf" <<'CONF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=32768:32768"]
[engine]
runtime = "runc"
CONF
export CONTAINERS_CONF=$W/containers.conf
PODMAN="$SUDO podman"

if [ "${FRESH_REBUILD_BASE:-0}" = 1 ]; then $PODMAN rmi -f "$IMAGE" >/dev/null 2>&1 || true; fi
if ! $PODMAN image exists "$IMAGE"; then
  # The mirror is read from this machine's configuration at run time, never
  # written into the project.
  sources=/etc/apt/sources.list.d/debian.sources
  mirror=$(sed -n 's/^URIs: *//p' "$sources" 2>/dev/null | head -n1)
  if [ -z "$mirror" ]; then
    mirror=$(awk '$1 == "deb" {print $2; exit}' /etc/apt/sources.list 2>/dev/null || true)
  fi
  [ -n "$mirror" ] || { echo "check-fresh-machine: no Debian mirror configured on this machine"; exit 2; }
  echo "check-fresh-machine: making the base image (debootstrap minbase bookworm)"
  $SUDO rm -rf "$W/rootfs"
  if ! $SUDO debootstrap --variant=minbase bookworm "$W/rootfs" "$mirror" >"$W/debootstrap.log" 2>&1; then
    echo "check-fresh-machine: debootstrap failed (log: $W/debootstrap.log)"; tail -n 5 "$W/debootstrap.log"; exit 2
  fi
  $SUDO rm -f "$W/rootfs/etc/apt/sources.list"
  if [ -f "$sources" ]; then
    $SUDO cp "$sources" "$W/rootfs/etc/apt/sources.list.d/"
  else
    $SUDO cp /etc/apt/sources.list "$W/rootfs/etc/apt/sources.list"
  fi
  $SUDO find "$W/rootfs/var/cache/apt/archives" -name '*.deb' -delete
  $SUDO rm -rf "$W/rootfs/var/lib/apt/lists/"*
  $SUDO tar -C "$W/rootfs" -c . | $PODMAN import - "$IMAGE" >/dev/null
  $SUDO rm -rf "$W/rootfs"
fi
if ! $PODMAN run --rm --network=host "$IMAGE" true >"$W/runtime.log" 2>&1; then
  echo "check-fresh-machine: the container runtime cannot start a container here:"; tail -n 5 "$W/runtime.log"
  exit 2
fi

# A fresh clone of the committed HEAD, owned by the container's user.
$SUDO rm -rf "$W/clone"
git clone -q "$proj" "$W/clone"
head=$(git -C "$W/clone" rev-parse --short HEAD)
if [ -n "$(git -C "$proj" status --porcelain --untracked-files=no)" ]; then
  echo "check-fresh-machine: note: uncommitted changes are not part of this check (HEAD $head)"
fi

# In the container: a shell and apt, then what a new user adds first; the
# command runs as an ordinary user with sudo, as on a workstation.
inner="set -e
apt-get update -qq >/dev/null
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends git ca-certificates sudo >/dev/null
useradd -m -s /bin/bash newuser
echo 'newuser ALL=(ALL) NOPASSWD:ALL' > /etc/sudoers.d/newuser
cp -a /clone /home/newuser/project
chown -R newuser:newuser /home/newuser/project
cd /home/newuser/project
sudo -u newuser -H bash -c $(printf '%q' "$cmd")
for p in ${FRESH_EXPORT:-}; do [ -e \"\$p\" ] && cp -r \"\$p\" /export/ || true; done"

echo "check-fresh-machine: running in a pristine Debian 12 container (HEAD $head): $cmd"
start=$(date +%s)
rm -rf "$W/export"; mkdir -p "$W/export"
if $PODMAN run --rm --network=host -v "$W/clone:/clone:ro" -v "$W/export:/export" "$IMAGE" bash -c "$inner" >"$W/log" 2>&1; then
  echo "check-fresh-machine: PASS in $(( $(date +%s) - start )) s: $cmd"
else
  echo "check-fresh-machine: FAIL after $(( $(date +%s) - start )) s: $cmd (log: $W/log); last lines:"
  tail -n 30 "$W/log"
  exit 1
fi
