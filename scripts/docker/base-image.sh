#!/usr/bin/env bash
# Build the Dockerfile's base image offline: a Debian bookworm root file system made by debootstrap
# from an apt mirror, with Python 3.11, pip, this machine's CA certificates and the CPU build of torch,
# imported into the local Docker engine as `python:3.11-slim`, so that the unedited Dockerfile builds
# where no container registry can be reached (an air-gapped site, or a machine whose only network is
# the package registries). Run as root, with a Docker engine running.
#
#   scripts/docker/base-image.sh                        # mirror from /etc/apt, torch==2.13.0 via `pip download`
#   scripts/docker/base-image.sh --mirror http://apt.example/debian --torch-wheel torch-2.13.0+cpu-....whl
#   scripts/docker/base-image.sh --pip-index https://pypi.example/simple   # the image's pip uses that index
#
# Options:
#   --tag TAG            image to create [python:3.11-slim]
#   --mirror URL         Debian mirror for debootstrap [the bookworm entry of /etc/apt/sources.list(.d)]
#   --suite SUITE        Debian suite [bookworm: its python3 is 3.11]
#   --torch-wheel FILE   the torch wheel to install [`pip download torch==$TORCH_VERSION --no-deps`]
#   --wheels DIR         install torch and its dependencies from DIR only (pip --no-index --find-links DIR)
#   --pip-index URL      write /etc/pip.conf in the image: index-url = URL (e.g. a local PyPI mirror)
#   --ca DIR             extra CA certificates (*.crt) to trust inside [/usr/local/share/ca-certificates]
#   --workdir DIR        scratch directory [a new one under ${TMPDIR:-/tmp}], removed at the end
#   --force              rebuild even if TAG already holds a base made from the same inputs
# Environment: TORCH_VERSION [2.13.0].
#
# The image is labelled with a hash of its inputs (this script, mirror, suite, CA files, wheel name,
# pip index): a second run with the same inputs keeps the image it finds and prints "up to date".
set -euo pipefail

tag=python:3.11-slim
mirror=""
suite=bookworm
wheel=""
wheels=""
pip_index=""
ca_dir=/usr/local/share/ca-certificates
workdir=""
force=0
torch_version=${TORCH_VERSION:-2.13.0}

die() { echo "base-image: $*" >&2; exit 1; }
while [ $# -gt 0 ]; do
    case "$1" in
        --tag) tag=$2; shift 2 ;;
        --mirror) mirror=$2; shift 2 ;;
        --suite) suite=$2; shift 2 ;;
        --torch-wheel) wheel=$2; shift 2 ;;
        --wheels) wheels=$2; shift 2 ;;
        --pip-index) pip_index=$2; shift 2 ;;
        --ca) ca_dir=$2; shift 2 ;;
        --workdir) workdir=$2; shift 2 ;;
        --force) force=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown option $1 (--help)" ;;
    esac
done

[ "$(id -u)" = 0 ] || die "debootstrap and chroot need root"
command -v debootstrap >/dev/null || die "debootstrap is not installed (apt-get install debootstrap)"
docker info >/dev/null 2>&1 || die "no Docker engine answers (docker info failed)"

# The mirror this machine's apt uses for the suite: deb822 (.sources) or one-line (.list) entries.
apt_mirror() {
    local f uri
    for f in /etc/apt/sources.list.d/*.sources; do
        [ -f "$f" ] || continue
        uri=$(awk -v suite="$suite" '
            BEGIN { RS = ""; FS = "\n" }
            {
                uris = ""; ok = 0; deb = 0
                for (i = 1; i <= NF; i++) {
                    if ($i ~ /^URIs:/) { sub(/^URIs:[ \t]*/, "", $i); split($i, u, /[ \t]+/); uris = u[1] }
                    if ($i ~ /^Suites:/) { n = split($i, s, /[ \t]+/); for (j = 2; j <= n; j++) if (s[j] == suite) ok = 1 }
                    if ($i ~ /^Types:/ && $i ~ /(^|[ \t])deb([ \t]|$)/) deb = 1
                }
                if (ok && deb && uris != "") { print uris; exit }
            }' "$f")
        [ -n "$uri" ] && { echo "$uri"; return; }
    done
    for f in /etc/apt/sources.list /etc/apt/sources.list.d/*.list; do
        [ -f "$f" ] || continue
        uri=$(sed -nE "s/^deb[[:space:]]+(\[[^]]*\][[:space:]]+)?([^[:space:]]+)[[:space:]]+${suite}[[:space:]].*/\2/p" "$f" | head -n 1)
        [ -n "$uri" ] && { echo "$uri"; return; }
    done
}
[ -n "$mirror" ] || mirror=$(apt_mirror)
[ -n "$mirror" ] || die "no apt entry for $suite found under /etc/apt: pass --mirror URL"

cas=()
if [ -d "$ca_dir" ]; then
    while IFS= read -r -d '' f; do cas+=("$f"); done < <(find "$ca_dir" -name '*.crt' -type f -print0 | sort -z)
fi

own_workdir=0
if [ -z "$workdir" ]; then
    workdir=$(mktemp -d "${TMPDIR:-/tmp}/uavmec-base.XXXXXX")
    own_workdir=1
fi
rootfs=$workdir/rootfs
cleanup() {
    for m in proc dev/pts dev sys; do
        mountpoint -q "$rootfs/$m" 2>/dev/null && umount -l "$rootfs/$m"
    done
    # The root file system (some 40,000 files) goes in the background: on a busy disk that took ~50 s.
    if [ "$own_workdir" = 1 ]; then (rm -rf "$workdir" > /dev/null 2>&1 &); fi
}
trap cleanup EXIT

t0=$SECONDS
phase() { echo "base-image: $(date +%T) $*"; }
if [ -z "$wheel" ] && [ -z "$wheels" ]; then
    mkdir -p "$workdir/wheel"
    # On this kind of machine pip finds the CPU wheel on disk (PIP_FIND_LINKS); elsewhere, from PyPI or
    # the index pip is configured with.
    python3 -m pip download --quiet --no-deps --dest "$workdir/wheel" "torch==$torch_version" \
        || die "pip download torch==$torch_version failed: pass --torch-wheel FILE or --wheels DIR"
    wheel=$(find "$workdir/wheel" -name 'torch-*.whl' | head -n 1)
fi
[ -z "$wheel" ] || [ -f "$wheel" ] || die "no such wheel: $wheel"

key=$( {
    sha256sum "$0" | cut -d' ' -f1
    echo "$mirror $suite $pip_index ${wheel##*/} ${wheels:+$(ls "$wheels" | sort | tr '\n' ' ')}"
    [ ${#cas[@]} -eq 0 ] || cat "${cas[@]}"
} | sha256sum | cut -c1-16)
if [ "$force" = 0 ] && [ "$(docker image inspect "$tag" --format '{{ index .Config.Labels "uavmec.base" }}' 2>/dev/null)" = "$key" ]; then
    echo "base-image: $tag is up to date (inputs $key)"
    exit 0
fi

# torch (and its dependencies) for the base, so the Dockerfile's torch line is already satisfied: by this
# machine's pip into a folder while debootstrap runs, where this Python is the suite's (3.11 for
# bookworm: the same wheels, the same byte code), else by the root file system's pip afterwards.
declare -A suite_python=([bookworm]=3.11 [trixie]=3.13)
host_python=$(python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')
site=""
if [ "${suite_python[$suite]:-}" = "$host_python" ]; then
    site=$workdir/site
    if [ -n "$wheels" ]; then
        python3 -m pip install --quiet --no-cache-dir --target "$site" --no-index --find-links "$wheels" \
            "torch==$torch_version" > "$workdir/torch.log" 2>&1 &
    else
        python3 -m pip install --quiet --no-cache-dir --target "$site" "$wheel" > "$workdir/torch.log" 2>&1 &
    fi
    torch_pid=$!
fi

phase "debootstrap $suite from $mirror"
# dpkg without fsync (as Debian's own container images): unpacking takes half the time.
mkdir -p "$rootfs/etc/dpkg/dpkg.cfg.d"
echo force-unsafe-io > "$rootfs/etc/dpkg/dpkg.cfg.d/docker-apt-speedup"
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
    "$suite" "$rootfs" "$mirror" > "$workdir/debootstrap.log" 2>&1 \
    || { tail -n 30 "$workdir/debootstrap.log" >&2; die "debootstrap failed (log above)"; }
t_boot=$SECONDS
phase "python, CA certificates, torch"

# pip may install into the system Python (this is a container's only Python); `python` is python3.
rm -f "$rootfs"/usr/lib/python3*/EXTERNALLY-MANAGED
ln -sf python3 "$rootfs/usr/bin/python"
[ -e "$rootfs/usr/bin/pip" ] || ln -sf pip3 "$rootfs/usr/bin/pip"

# HTTPS from the image (pip) trusts what this machine trusts: its extra CAs (an intercepting proxy's).
if [ ${#cas[@]} -gt 0 ]; then
    mkdir -p "$rootfs/usr/local/share/ca-certificates/host"
    cp "${cas[@]}" "$rootfs/usr/local/share/ca-certificates/host/"
fi
chroot "$rootfs" /usr/sbin/update-ca-certificates > /dev/null

if [ -n "$pip_index" ]; then
    host=$(echo "$pip_index" | sed -E 's#^[a-z]+://([^/:]+).*#\1#')
    printf '[global]\nindex-url = %s\ntrusted-host = %s\n' "$pip_index" "$host" > "$rootfs/etc/pip.conf"
fi

if [ -n "$site" ]; then
    wait "$torch_pid" || { tail -n 30 "$workdir/torch.log" >&2; die "pip install torch failed (log above)"; }
    dist=$rootfs/usr/local/lib/python$host_python/dist-packages
    [ -x "$rootfs/usr/bin/python$host_python" ] || die "the root file system has no python$host_python"
    mkdir -p "$dist"
    rm -rf "$site/bin"  # torchrun & co. with this machine's interpreter in their #! line
    mv "$site"/* "$dist/"
else
    cp /etc/resolv.conf "$rootfs/etc/resolv.conf"
    mount -t proc proc "$rootfs/proc"
    pip_in_root=(env -i PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8
                 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_ROOT_USER_ACTION=ignore
                 chroot "$rootfs" python3 -m pip install --quiet)
    if [ -n "$wheels" ]; then
        mkdir -p "$rootfs/tmp/wheels"
        cp "$wheels"/* "$rootfs/tmp/wheels/"
        "${pip_in_root[@]}" --no-index --find-links /tmp/wheels "torch==$torch_version"
    else
        cp "$wheel" "$rootfs/tmp/"
        "${pip_in_root[@]}" "/tmp/${wheel##*/}"
    fi
    umount "$rootfs/proc"
fi
t_torch=$SECONDS
phase "slim, import"

# Slim it: no package lists, downloaded .debs, docs or scratch files (the byte code stays: the
# services run as a user that could not write it, and would compile torch at every start).
rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/* "$rootfs"/var/cache/debconf/*-old \
       "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/info/* "$rootfs"/tmp/* \
       "$rootfs"/var/log/*.log "$rootfs"/root/.cache
: > "$rootfs/etc/resolv.conf"   # Docker provides its own

tar --numeric-owner -C "$rootfs" -c . | docker import \
    --change 'ENV LANG=C.UTF-8' \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["python3"]' \
    --change "LABEL uavmec.base=$key" \
    --change "LABEL org.opencontainers.image.description=\"debootstrap $suite minbase, python3, torch: scripts/docker/base-image.sh\"" \
    - "$tag" > /dev/null
t_end=$SECONDS
size=$(docker image inspect "$tag" --format '{{.Size}}')
echo "base-image: $tag ($((size / 1000000)) MB, inputs $key): debootstrap $((t_boot - t0)) s," \
     "torch $((t_torch - t_boot)) s, import $((t_end - t_torch)) s"
