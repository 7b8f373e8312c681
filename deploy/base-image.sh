#!/usr/bin/env bash
# Builds the local base image that deploy/Dockerfile starts FROM, without any container registry:
# a Debian bookworm root made by debootstrap (minbase + what a dynamically linked Rust binary
# needs), imported with `docker import`.
#
#   deploy/base-image.sh            # builds foresight-base:bookworm unless it exists
#   FORCE=1 deploy/base-image.sh    # rebuilds it
#
# Environment: BASE_IMAGE (tag, default foresight-base:bookworm), DEBIAN_MIRROR
# (default http://deb.debian.org/debian), SUITE (default bookworm).
# Needs root (debootstrap) and a reachable Debian mirror; installs debootstrap with apt-get if
# it is missing. On a machine with a registry you may skip this and build with
#   docker build --build-arg BASE=debian:bookworm-slim ...
set -euo pipefail

BASE_IMAGE="${BASE_IMAGE:-foresight-base:bookworm}"
SUITE="${SUITE:-bookworm}"
DEBIAN_MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
# libc6 and libgcc-s1 are what `ldd` lists for a Rust binary (libc.so.6, libgcc_s.so.1,
# libm, ld-linux); minbase has them already, named here so that a change upstream fails loudly.
# ca-certificates for TLS endpoints (zenoh tls/quic, if the build has them).
PACKAGES="ca-certificates,libgcc-s1,libc6"

if [ "${FORCE:-0}" != 1 ] && docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
    echo "base-image: $BASE_IMAGE exists; skipping (FORCE=1 to rebuild)"
    exit 0
fi

SUDO=""
if [ "$(id -u)" != 0 ]; then
    SUDO="sudo"
fi

if ! command -v debootstrap >/dev/null 2>&1; then
    echo "base-image: installing debootstrap"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq debootstrap >/dev/null
fi

start=$(date +%s)
root="$(mktemp -d /tmp/foresight-base.XXXXXX)"
cleanup() { $SUDO rm -rf "$root"; }
trap cleanup EXIT

echo "base-image: debootstrap --variant=minbase $SUITE from $DEBIAN_MIRROR into $root"
$SUDO debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$root" "$DEBIAN_MIRROR" \
    >"$root.log" 2>&1 || {
    tail -n 40 "$root.log" >&2
    echo "base-image: debootstrap failed (full log: $root.log)" >&2
    exit 1
}

# Slim it down: no package caches, lists, docs or locales in the image.
$SUDO chroot "$root" apt-get clean
$SUDO rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/* "$root"/usr/share/doc/* \
    "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/var/log/*.log "$root"/tmp/*
# Find every locale directory but C/English so messages stay readable.
$SUDO find "$root"/usr/share/locale -mindepth 1 -maxdepth 1 -type d ! -name 'en*' \
    -exec rm -rf {} + 2>/dev/null || true

echo "base-image: docker import as $BASE_IMAGE"
$SUDO tar -C "$root" --numeric-owner -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["/bin/bash"]' \
    --message "debootstrap --variant=minbase $SUITE ($PACKAGES)" \
    - "$BASE_IMAGE" >/dev/null
rm -f "$root.log"

docker run --rm "$BASE_IMAGE" sh -c 'test -e /lib/x86_64-linux-gnu/libgcc_s.so.1 || test -e /usr/lib/x86_64-linux-gnu/libgcc_s.so.1 || test -n "$(find / -xdev -name libgcc_s.so.1 -print -quit)"' \
    || { echo "base-image: libgcc_s.so.1 missing in $BASE_IMAGE" >&2; exit 1; }
echo "base-image: $BASE_IMAGE built in $(( $(date +%s) - start ))s ($(docker image inspect -f '{{.Size}}' "$BASE_IMAGE" | awk '{printf "%.0f MB", $1/1e6}'))"
