#!/usr/bin/env bash
# Builds the foresight image from a host-built binary:
#
#   deploy/build-image.sh                  # cargo build --release if needed, then docker build
#
# Environment:
#   IMAGE   tag to build (default foresight:latest; docker-compose.yml uses FORESIGHT_IMAGE)
#   BASE    base image (default foresight-base:bookworm, made by deploy/base-image.sh, which
#           this script runs when BASE is that tag and it is missing; with a registry,
#           BASE=debian:bookworm-slim works the same)
#   BINARY  prebuilt binary, relative to the repository root or absolute
#           (default target/release/foresight, or $CARGO_TARGET_DIR/release/foresight)
#   REBUILD=1  run `cargo build --release` even when the binary exists (cargo is incremental)
set -euo pipefail
cd "$(dirname "$0")/.."

IMAGE="${IMAGE:-foresight:latest}"
BASE="${BASE:-foresight-base:bookworm}"
BINARY="${BINARY:-${CARGO_TARGET_DIR:-target}/release/foresight}"

if [ ! -x "$BINARY" ] || [ "${REBUILD:-0}" = 1 ]; then
    echo "build-image: cargo build --release (binary $BINARY)"
    cargo build --release --bin foresight
fi
[ -x "$BINARY" ] || { echo "build-image: $BINARY is missing or not executable" >&2; exit 1; }

if [ "$BASE" = foresight-base:bookworm ] && ! docker image inspect "$BASE" >/dev/null 2>&1; then
    BASE_IMAGE="$BASE" deploy/base-image.sh
fi

# The build context holds only the binary: the repository (and target/) can be many GB.
ctx="$(mktemp -d /tmp/foresight-image.XXXXXX)"
trap 'rm -rf "$ctx"' EXIT
mkdir -p "$ctx/target/release"
cp "$BINARY" "$ctx/target/release/foresight"
cp deploy/Dockerfile "$ctx/Dockerfile"

start=$(date +%s)
docker build -q --build-arg BASE="$BASE" -t "$IMAGE" "$ctx" >/dev/null
echo "build-image: $IMAGE from $BASE with $BINARY in $(( $(date +%s) - start ))s"
docker run --rm --entrypoint /usr/local/bin/foresight "$IMAGE" --version 2>/dev/null \
    || docker run --rm --entrypoint /usr/local/bin/foresight "$IMAGE" --help >/dev/null
