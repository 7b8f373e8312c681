# A foresight cluster on one machine (docs/deploy.md, docs/security.md):
#
#   deploy/base-image.sh && deploy/build-image.sh       # offline image build (once per binary)
#   export GRAFANA_ADMIN_PASSWORD='<a password>'          # required by this file (Grafana's admin)
#   docker-compose -f deploy/docker-compose.yml up -d --scale actor=8
#   docker-compose -f deploy/docker-compose.yml --profile observability up -d --scale actor=4   # + Prometheus, Grafana
#
# On by default (docs/security.md):
# - Zenoh mutual TLS and the router's access-control rules. The one-shot `certs` service runs
#   `foresight certs init` on the first `up` (a CA, a certificate per role and
#   FORESIGHT_ACTOR_SLOTS (16) per-actor slots `actor.a1` .. `actor.a16`, kept in the certs-ca
#   volume, which only `certs` mounts) and copies each role's pair + ca.pem into that role's
#   volume (certs-router, certs-learner, certs-labeler), mounted read-only by that role only;
#   the slots' pairs go to certs-actor, the actors' pool. Each actor replica claims a slot of
#   its own (its id becomes `a<N>`, kept across restarts), so the router confines it to its own
#   episodes and acks; a 17th replica waits for a free slot (one whose holder stopped 90 s ago). Every service's link is quic/... (QUIC, TLS 1.3 with mutual authentication;
#   the router also listens on tls/... over TCP for clients that need it, docs/security.md); a
#   client without a certificate of this CA is refused at the handshake, and each certificate may
#   only use its role's keys.
# - Signed weights, acks and labeled episodes: the one-shot `keys` service makes the signing keys
#   on the first `up` into one volume per role: the learner's secret key only in keys-learner,
#   the labeler's only in keys-labeler, the public keys in keys-public (mounted by every actor).
# - Every container runs as uid/gid 10001 (the image's `foresight` user; Prometheus and Grafana
#   as their images' own users), with a read-only root filesystem, writable volumes only where
#   the service keeps state and a small /tmp tmpfs, a memory limit, no capabilities and
#   no-new-privileges.
# - The router's Zenoh port on 127.0.0.1 unless FORESIGHT_ROUTER_PUBLISH opens it, metrics and
#   Prometheus/Grafana on 127.0.0.1, Grafana without anonymous viewing and without a default
#   password: GRAFANA_ADMIN_PASSWORD must be set, or every compose command on this file stops
#   with "set GRAFANA_ADMIN_PASSWORD".
#
# Every service is a Zenoh client of `router` (quic/router:7447); actors on other machines connect
# to the router's published port (FORESIGHT_ROUTER_PUBLISH, default 127.0.0.1:7447, UDP for quic/
# and TCP for tls/; set e.g. 0.0.0.0:7447 to open it to other machines) with the actor
# certificate, and FORESIGHT_ROUTER_HOST
# names the host they connect to, so that the router's certificate is valid for it.
# Metrics: each service serves /metrics on its default port (router 9101, labeler 9102,
# actor 9103, learner 9104), published on an ephemeral 127.0.0.1 port
# (`docker-compose port learner 9104`, `docker-compose port --index 2 actor 9103`).
# State lives in named volumes (below); `down` then `up` keeps it, `down -v` deletes it.
# Works with Compose v2 (`docker compose`) and docker-compose 1.29+ (profiles need 1.28+).

x-foresight: &foresight
  image: ${FORESIGHT_IMAGE:-foresight:latest}
  init: true
  restart: unless-stopped
  stop_grace_period: 30s
  networks: [foresight]
  # The image's unprivileged user; its volume mount points are owned by it (deploy/Dockerfile).
  user: "10001:10001"
  read_only: true
  tmpfs: ["/tmp:size=64m,mode=1777"]
  mem_limit: 512m
  cap_drop: [ALL]
  security_opt: ["no-new-privileges=true"]

x-env: &env
  FORESIGHT_ROUTER: quic/router:7447
  FORESIGHT_NAMESPACE: ${FORESIGHT_NAMESPACE:-foresight}
  RUST_LOG: ${RUST_LOG:-info}
  # A panic or an aborted allocation prints its backtrace (docs/security.md, "Known problems");
  # errors do not capture one (RUST_LIB_BACKTRACE=0), so refusing a flood stays cheap.
  RUST_BACKTRACE: "1"
  RUST_LIB_BACKTRACE: "0"

services:
  # One-shot: the TLS certificates (docs/security.md), made once, kept across `down`/`up`.
  # `foresight certs init` writes the CA and every role's pair to certs-ca; each role's pair and
  # ca.pem are then copied to that role's own volume. Arguments after the service name go to
  # `certs init`, e.g. to remake every certificate for another router host name:
  #   docker-compose -f deploy/docker-compose.yml run --rm certs --force --host cluster.example.org
  # (then `docker-compose ... up -d --force-recreate --scale actor=N` so each service loads its new pair).
  certs:
    <<: *foresight
    restart: "no"
    mem_limit: 64m
    entrypoint:
      - /bin/sh
      - -ec
      - |
        foresight certs init /certs/ca --host router --actor-slots ${FORESIGHT_ACTOR_SLOTS:-16} "$$@"
        for role in router learner labeler; do
          cp /certs/ca/ca.pem /certs/ca/$$role.pem /certs/ca/$$role.key /certs/$$role/
          chmod 0600 /certs/$$role/$$role.key
        done
        # The actors' pool: ca.pem and one pair per slot, no shared actor pair.
        rm -f /certs/actor/actor.pem /certs/actor/actor.key
        cp /certs/ca/ca.pem /certs/ca/actor.a*.pem /certs/ca/actor.a*.key /certs/actor/
        chmod 0600 /certs/actor/actor.a*.key
        echo "certs: ca.pem, <role>.pem and <role>.key copied to /certs/<role> for router, learner, labeler; $$(ls /certs/actor | grep -c '^actor\.a.*\.pem$$') actor slot pairs + ca.pem to /certs/actor"
      - certs
    command: ["--if-missing", "--host", "${FORESIGHT_ROUTER_HOST:-localhost}"]
    volumes:
      - certs-ca:/certs/ca
      - certs-router:/certs/router
      - certs-learner:/certs/learner
      - certs-labeler:/certs/labeler
      - certs-actor:/certs/actor

  # One-shot: the learner's and the labeler's signing keys, made once, kept across `down`/`up`.
  keys:
    <<: *foresight
    restart: "no"
    mem_limit: 64m
    command: ["keys", "init", "/keys", "--per-role", "--if-missing"]
    volumes:
      - keys-learner:/keys/learner
      - keys-labeler:/keys/labeler
      - keys-public:/keys/public

  router:
    <<: *foresight
    command: ["router"]
    mem_limit: ${FORESIGHT_ROUTER_MEM:-256m}
    environment:
      FORESIGHT_LISTEN: quic/0.0.0.0:7447,tls/0.0.0.0:7447
      FORESIGHT_NAMESPACE: ${FORESIGHT_NAMESPACE:-foresight}
      RUST_LOG: ${RUST_LOG:-info}
      RUST_BACKTRACE: "1"
      RUST_LIB_BACKTRACE: "0"
      FORESIGHT_ZENOH__TLS__CA: /certs/router/ca.pem
      FORESIGHT_ZENOH__TLS__CERT: /certs/router/router.pem
      FORESIGHT_ZENOH__TLS__KEY: /certs/router/router.key
      # Default deny; each certificate's common name (its role) may use its role's keys only,
      # and each actor slot `actor.a<N>` only actor a<N>'s episodes and acks.
      FORESIGHT_ROUTER__ACCESS_CONTROL__ENABLED: "true"
      FORESIGHT_ROUTER__ACCESS_CONTROL__ACTOR_SLOTS: ${FORESIGHT_ACTOR_SLOTS:-16}
    volumes:
      - certs-router:/certs/router:ro
    ports:
      - "${FORESIGHT_ROUTER_PUBLISH:-127.0.0.1:7447}:7447/udp"
      - "${FORESIGHT_ROUTER_PUBLISH:-127.0.0.1:7447}:7447/tcp"
      - "127.0.0.1::9101"
    depends_on:
      certs: {condition: service_completed_successfully}

  learner:
    <<: *foresight
    command: ["learner"]
    mem_limit: ${FORESIGHT_LEARNER_MEM:-4g}
    environment:
      <<: *env
      FORESIGHT_ZENOH__TLS__CA: /certs/learner/ca.pem
      FORESIGHT_ZENOH__TLS__CERT: /certs/learner/learner.pem
      FORESIGHT_ZENOH__TLS__KEY: /certs/learner/learner.key
      # run_dir holds weights_version, replay/ (the replay store) and checkpoints/.
      FORESIGHT_LEARNER__RUN_DIR: /data/learner
      # The offline dataset (`docker-compose run --rm dataset` writes it). Without a dataset
      # the learner starts only from a checkpoint in run_dir or learner.init_checkpoint.
      FORESIGHT_LEARNER__DATASET_DIR: /datasets/offline
      FORESIGHT_LEARNER__SIGNING_KEY: /keys/learner/learner.key
      FORESIGHT_LEARNER__LABELER_PUBLIC_KEY: /keys/public/labeler.pub
    volumes:
      - certs-learner:/certs/learner:ro
      - keys-learner:/keys/learner:ro
      - keys-public:/keys/public:ro
      - learner-state:/data/learner
      - replay:/data/learner/replay
      - checkpoints:/data/learner/checkpoints
      - datasets:/datasets:ro
    ports:
      - "127.0.0.1::9104"
    depends_on:
      router: {condition: service_started}
      keys: {condition: service_completed_successfully}

  labeler:
    <<: *foresight
    command: ["labeler"]
    mem_limit: ${FORESIGHT_LABELER_MEM:-512m}
    environment:
      <<: *env
      FORESIGHT_ZENOH__TLS__CA: /certs/labeler/ca.pem
      FORESIGHT_ZENOH__TLS__CERT: /certs/labeler/labeler.pem
      FORESIGHT_ZENOH__TLS__KEY: /certs/labeler/labeler.key
      FORESIGHT_LABELER__ANNOTATION_DIR: /annotations
      FORESIGHT_LABELER__SIGNING_KEY: /keys/labeler/labeler.key
    volumes:
      - certs-labeler:/certs/labeler:ro
      - keys-labeler:/keys/labeler:ro
      # Holds episodes that can't be labeled yet (hold_dir runs/labeler/unlabeled).
      - labeler-state:/data
      - annotations:/annotations:ro
    ports:
      - "127.0.0.1::9102"
    depends_on:
      router: {condition: service_started}
      keys: {condition: service_completed_successfully}

  # Scalable: no container_name, no fixed host port. Each replica claims a certificate slot of
  # the pool in certs-actor (mounted read-write: the claims live there), which sets its actor
  # id (`a<N>`) and its TLS pair; the slot is remembered in /data/spool.slot, beside the
  # spool, so a restarted replica takes its own slot back (docs/security.md). Each replica keeps its spool (finished episodes not yet acked by the
  # learner) under /data/spool, on an anonymous volume of its own: `docker kill` + `docker
  # start` (and `restart`, `stop`/`start`, a recreate by `up`) keep it; `down` removes the
  # containers and leaves their spools behind unattached, so let spools drain first
  # (foresight_spool_depth 0).
  actor:
    <<: *foresight
    command: ["actor"]
    mem_limit: ${FORESIGHT_ACTOR_MEM:-1g}
    environment:
      <<: *env
      FORESIGHT_ACTOR__CERTIFICATE_POOL: /certs/actor
      FORESIGHT_ACTOR__SPOOL_DIR: /data/spool
      FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY: /keys/public/learner.pub
    volumes:
      - certs-actor:/certs/actor
      - keys-public:/keys/public:ro
      - /data
    ports:
      - "127.0.0.1::9103"
    depends_on:
      router: {condition: service_started}
      keys: {condition: service_completed_successfully}

  # One-shot: an offline dataset in the `datasets` volume, e.g.
  #   docker-compose -f deploy/docker-compose.yml run --rm dataset
  #   DATASET_EXPERT=20 DATASET_AUTONOMOUS=10 docker-compose ... run --rm dataset
  dataset:
    <<: *foresight
    profiles: [tools]
    restart: "no"
    mem_limit: ${FORESIGHT_DATASET_MEM:-2g}
    command:
      - dataset
      - generate
      - --out
      - /datasets/offline
      - --expert
      - "${DATASET_EXPERT:-200}"
      - --autonomous
      - "${DATASET_AUTONOMOUS:-100}"
    volumes:
      - datasets:/datasets

  # Prometheus and Grafana run as their images' own users (nobody, grafana 472), which own
  # their data directories in those images.
  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0}
    profiles: [observability]
    restart: unless-stopped
    networks: [foresight]
    user: "65534:65534"
    read_only: true
    tmpfs: ["/tmp:size=16m,mode=1777"]
    mem_limit: ${PROMETHEUS_MEM:-1g}
    cap_drop: [ALL]
    security_opt: ["no-new-privileges=true"]
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=30d
    volumes:
      - ./prometheus:/etc/prometheus:ro
      - prometheus-data:/prometheus
    ports:
      - "${PROMETHEUS_PUBLISH:-127.0.0.1:9090}:9090"

  grafana:
    image: ${GRAFANA_IMAGE:-grafana/grafana:11.1.0}
    profiles: [observability]
    restart: unless-stopped
    networks: [foresight]
    user: "472:0"
    read_only: true
    tmpfs: ["/tmp:size=16m,mode=1777", "/var/log/grafana:size=16m,uid=472"]
    mem_limit: ${GRAFANA_MEM:-512m}
    cap_drop: [ALL]
    security_opt: ["no-new-privileges=true"]
    environment:
      # No anonymous viewing and no default password: GRAFANA_ADMIN_PASSWORD is required.
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD to the Grafana admin password (export GRAFANA_ADMIN_PASSWORD=... or a line in deploy/.env; docs/security.md)}
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/foresight.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "${GRAFANA_PUBLISH:-127.0.0.1:3000}:3000"
    depends_on: [prometheus]

networks:
  foresight: {}

volumes:
  certs-ca: {}
  certs-router: {}
  certs-learner: {}
  certs-labeler: {}
  certs-actor: {}
  keys-learner: {}
  keys-labeler: {}
  keys-public: {}
  datasets: {}
  replay: {}
  checkpoints: {}
  learner-state: {}
  labeler-state: {}
  annotations: {}
  prometheus-data: {}
  grafana-data: {}
