# The foresight image: one binary, every role a subcommand (router, learner, labeler, actor, up, ...).
#
# The binary is built on the host by `cargo build --release` (the profile the tests use) and
# copied in; deploy/build-image.sh does both. The build context is the repository root:
#
#   deploy/base-image.sh && deploy/build-image.sh                 # offline: local Debian base
#   docker build --build-arg BASE=debian:bookworm-slim \
#       -f deploy/Dockerfile -t foresight:latest .                # with a registry
#
# BASE defaults to the image deploy/base-image.sh makes with debootstrap + docker import, so no
# registry is needed; debian:bookworm-slim is the same Debian release and works the same (the
# binary needs only libc6 and libgcc-s1, which both have).
ARG BASE=foresight-base:bookworm
FROM ${BASE}

ARG BINARY=target/release/foresight
COPY ${BINARY} /usr/local/bin/foresight

# Every service keeps its state under /data (its working directory, so relative default paths
# such as runs/... land there); docker-compose.yml mounts named volumes on it.
WORKDIR /data
ENV RUST_LOG=info
# 7447: Zenoh (router). /metrics (metrics.listen defaults): router 9101, labeler 9102,
# actor 9103, learner 9104. A bare binary serves them on 127.0.0.1; in the image they listen on
# every interface of the container, so that compose can publish them.
ENV FORESIGHT_METRICS_HOST=0.0.0.0
EXPOSE 7447 9101 9102 9103 9104
# Run with an init (`docker run --init`, compose `init: true`) so signals reach the service.
ENTRYPOINT ["/usr/local/bin/foresight"]
CMD ["--help"]
