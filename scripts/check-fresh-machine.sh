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
#   scripts/check-fresh-machine.sh --metaworld   # the Meta-World extra: install-deps.sh --metaworld
#                                                # (PyPI), then one short rendered episode written
# pip inside the container is set up as this machine's pip: its configuration
# files (/etc/pip.conf, /etc/xdg/pip/pip.conf, the user's), its PIP_* variables,
# and the certificate files and find-links folders they name (mounted read-only),
# so a pip that works here works there, and one that fails there fails for the
# project's reasons.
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
elif [ "${1:-}" = "--metaworld" ]; then
  cmd='bash scripts/install-deps.sh --metaworld && .venv-metaworld/bin/python -m reds_metaworld generate --task push --episodes 1 --policy expert --seed 0 --out /tmp/mw-check --max_steps 40 && test -f /tmp/mw-check/ep_000000/corner/000040.png'
else
  cmd=${1:?usage: check-fresh-machine.sh COMMAND | --configure | --metaworld}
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

# pip as this machine's (see the header): the configuration files go to the
# same places in the container, the files and folders they or the PIP_*
# variables name are mounted read-only under /etc/reds-host-pip (certificate
# paths rewritten there: the container's own /etc/ssl is Debian's) or, for
# folders, at the same path.
rm -rf "$W/pip"; mkdir -p "$W/pip/conf"
PIP_MOUNTS=()
PIP_ENV=()
MAPPED=""
map_path() {  # map_path PATH: sets MAPPED to the path the container sees for PATH
  local path=$1
  if [ -d "$path" ]; then
    PIP_MOUNTS+=(-v "$path:$path:ro"); MAPPED=$path; return
  fi
  MAPPED="/etc/reds-host-pip/${#PIP_MOUNTS[@]}-$(basename "$path")"
  PIP_MOUNTS+=(-v "$path:$MAPPED:ro")
}
REWRITTEN=""
rewrite_paths() {  # rewrite_paths TEXT: sets REWRITTEN to TEXT with the existing paths it names mapped
  local word
  REWRITTEN=$1
  for word in $(printf '%s' "$1" | grep -oE '/[^ "'"'"'=,]+' | sort -u); do
    [ -e "$word" ] || continue
    map_path "$word"
    REWRITTEN=${REWRITTEN//"$word"/"$MAPPED"}
  done
}
user_home=$(getent passwd "${SUDO_USER:-$(id -un)}" | cut -d: -f6)
PIP_CONF_COPIES=""
n=0
for conf in /etc/pip.conf /etc/xdg/pip/pip.conf "$user_home/.config/pip/pip.conf" "$user_home/.pip/pip.conf"; do
  [ -f "$conf" ] || continue
  case $conf in
    "$user_home"/*) dest=/home/newuser/${conf#"$user_home"/} ;;
    *) dest=$conf ;;
  esac
  rewrite_paths "$(cat "$conf")"
  printf '%s\n' "$REWRITTEN" > "$W/pip/conf/$n"
  PIP_CONF_COPIES+="mkdir -p $(dirname "$dest") && cp /host-pip/$n $dest && chmod a+r $dest
"
  n=$((n + 1))
done
while IFS='=' read -r name value; do
  rewrite_paths "$value"
  PIP_ENV+=("$name=$REWRITTEN")
done < <(env | grep -E '^PIP_[A-Z_]+=' || true)
pip_env_args=""
for e in "${PIP_ENV[@]}"; do pip_env_args+=" $(printf '%q' "$e")"; done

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
${PIP_CONF_COPIES}chown -R newuser:newuser /home/newuser
sudo -u newuser -H env${pip_env_args} bash -c $(printf '%q' "$cmd")
for p in ${FRESH_EXPORT:-}; do [ -e \"\$p\" ] && cp -r \"\$p\" /export/ || true; done"

echo "check-fresh-machine: running in a pristine Debian 12 container (HEAD $head): $cmd"
start=$(date +%s)
rm -rf "$W/export"; mkdir -p "$W/export"
if $PODMAN run --rm --network=host -v "$W/clone:/clone:ro" -v "$W/export:/export" \
    -v "$W/pip/conf:/host-pip:ro" "${PIP_MOUNTS[@]}" "$IMAGE" bash -c "$inner" >"$W/log" 2>&1; then
  echo "check-fresh-machine: PASS in $(( $(date +%s) - start )) s: $cmd"
else
  echo "check-fresh-machine: FAIL after $(( $(date +%s) - start )) s: $cmd (log: $W/log); last lines:"
  tail -n 30 "$W/log"
  exit 1
fi
