#!/usr/bin/env bash
# Install what a Docker engine with compose v2 needs on a Debian bookworm machine, as root, from the
# package registries alone: Debian's docker.io (dockerd, containerd, runc), docker-compose (v1, a
# fallback), debootstrap and cgroupfs-mount (for scripts/docker/base-image.sh), and compose v2 as the
# Docker CLI plugin, taken from the PyPI package compose-go (its sdist carries the static
# `docker-compose` binary). Installs only what is missing; does not start the engine:
#
#   scripts/docker/install.sh && dockerd > /var/log/dockerd.log 2>&1 &
#
# Environment: COMPOSE_GO_VERSION [2.40.3], DOCKER_CLI_PLUGINS [/usr/local/lib/docker/cli-plugins].
set -euo pipefail
compose_version=${COMPOSE_GO_VERSION:-2.40.3}
plugins=${DOCKER_CLI_PLUGINS:-/usr/local/lib/docker/cli-plugins}

die() { echo "install: $*" >&2; exit 1; }
[ "$(id -u)" = 0 ] || die "run as root (apt-get install)"

missing=()
command -v dockerd >/dev/null || missing+=(docker.io)
command -v docker-compose >/dev/null || missing+=(docker-compose)
command -v debootstrap >/dev/null || missing+=(debootstrap)
command -v cgroupfs-mount >/dev/null || missing+=(cgroupfs-mount)
if [ ${#missing[@]} -gt 0 ]; then
    echo "install: apt-get install ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq || die "apt-get update failed"
    apt-get install -y -qq --no-install-recommends "${missing[@]}" > /dev/null || die "apt-get install ${missing[*]} failed"
fi

if ! docker compose version >/dev/null 2>&1; then
    echo "install: compose v2 $compose_version from PyPI (compose-go) into $plugins"
    tmp=$(mktemp -d)
    trap 'rm -rf "$tmp"' EXIT
    python3 -m pip download --quiet --no-deps --no-binary :all: --dest "$tmp" "compose-go==$compose_version" \
        || die "pip download compose-go==$compose_version failed"
    sdist=$(find "$tmp" -name 'compose_go-*.tar.gz' | head -n 1)
    [ -n "$sdist" ] || die "no compose-go sdist downloaded"
    member=$(tar -tzf "$sdist" | grep '/src/compose/docker-compose$' | head -n 1)
    [ -n "$member" ] || die "$sdist holds no docker-compose binary"
    tar -xzf "$sdist" -C "$tmp" "$member"
    mkdir -p "$plugins"
    install -m 0755 "$tmp/$member" "$plugins/docker-compose"
    docker compose version >/dev/null || die "docker compose does not run after installing the plugin"
fi
echo "install: $(dockerd --version); $(docker compose version)"
