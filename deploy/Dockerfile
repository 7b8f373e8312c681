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

# Every service runs as the unprivileged user `foresight`, uid/gid 10001 (docker-compose.yml
# sets the same `user:`). The directories compose mounts volumes on exist here, owned by that
# user: docker copies a directory's owner into a named or anonymous volume the first time the
# volume is mounted there, so fresh volumes are writable by uid 10001 without a chown. The
# root filesystem itself can then be read-only (compose: `read_only: true`).
#   /data                       working directory; labeler hold dir, actor spool
#   /data/learner{,/replay,/checkpoints}   learner run dir, replay store, checkpoints
#   /keys/{learner,labeler,public}         signing keys (`foresight keys init --per-role`)
#   /certs/{ca,router,learner,labeler,actor}  TLS certificates (`foresight certs init`)
#   /datasets, /annotations     offline datasets, annotation files
RUN groupadd --gid 10001 foresight \
    && useradd --uid 10001 --gid 10001 --no-create-home --home-dir /data \
        --shell /usr/sbin/nologin foresight \
    && mkdir -p /data/learner/replay /data/learner/checkpoints \
        /keys/learner /keys/labeler /keys/public \
        /certs/ca /certs/router /certs/learner /certs/labeler /certs/actor \
        /datasets /annotations \
    && chown -R 10001:10001 /data /keys /certs /datasets /annotations \
    && chmod 0700 /keys/learner /keys/labeler /certs/ca /certs/router /certs/learner \
        /certs/labeler /certs/actor
USER 10001:10001

# Every service keeps its state under /data (its working directory, so relative default paths
# such as runs/... land there); docker-compose.yml mounts named volumes on it.
WORKDIR /data
ENV RUST_LOG=info HOME=/data
# 7447: Zenoh (router). /metrics (metrics.listen defaults): router 9101, labeler 9102,
# actor 9103, learner 9104. A bare binary serves them on 127.0.0.1; in the image they listen on
# every interface of the container, so that compose can publish them.
ENV FORESIGHT_METRICS_HOST=0.0.0.0
EXPOSE 7447 9101 9102 9103 9104
# Run with an init (`docker run --init`, compose `init: true`) so signals reach the service.
ENTRYPOINT ["/usr/local/bin/foresight"]
CMD ["--help"]
