# A foresight cluster on one machine (docs/deploy.md):
#
#   deploy/base-image.sh && deploy/build-image.sh       # offline image build (once per binary)
#   docker compose -f deploy/docker-compose.yml up -d --scale actor=8
#   docker compose -f deploy/docker-compose.yml --profile observability up -d   # + Prometheus, Grafana
#
# Every service is a Zenoh client of `router`; actors on other machines connect to the router's
# published port (FORESIGHT_ROUTER_PUBLISH, default 127.0.0.1:7447; set e.g. 0.0.0.0:7447 to
# open it to other machines, docs/security.md).
# Signing keys (docs/security.md): the one-shot `keys` service makes them on the first `up`
# into one volume per role: the learner's secret key only in keys-learner, the labeler's only in
# keys-labeler, the public keys in keys-public (mounted by every actor).
# Metrics: each service serves /metrics on its default port (router 9101, labeler 9102,
# actor 9103, learner 9104), published on an ephemeral 127.0.0.1 port
# (`docker compose port learner 9104`, `docker compose port --index 2 actor 9103`).
# State lives in named volumes (below); `down` then `up` keeps it, `down -v` deletes it.
# Works with Compose v2 (`docker compose`) and docker-compose 1.29+ (profiles need 1.28+).

x-foresight: &foresight
  image: ${FORESIGHT_IMAGE:-foresight:latest}
  init: true
  restart: unless-stopped
  stop_grace_period: 30s
  networks: [foresight]
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]

x-env: &env
  FORESIGHT_ROUTER: tcp/router:7447
  FORESIGHT_NAMESPACE: ${FORESIGHT_NAMESPACE:-foresight}
  RUST_LOG: ${RUST_LOG:-info}

services:
  # One-shot: the learner's and the labeler's signing keys, made once, kept across `down`/`up`.
  keys:
    <<: *foresight
    restart: "no"
    command: ["keys", "init", "/keys", "--per-role", "--if-missing"]
    volumes:
      - keys-learner:/keys/learner
      - keys-labeler:/keys/labeler
      - keys-public:/keys/public

  router:
    <<: *foresight
    command: ["router"]
    environment:
      FORESIGHT_LISTEN: tcp/0.0.0.0:7447
      FORESIGHT_NAMESPACE: ${FORESIGHT_NAMESPACE:-foresight}
      RUST_LOG: ${RUST_LOG:-info}
    ports:
      - "${FORESIGHT_ROUTER_PUBLISH:-127.0.0.1:7447}:7447"
      - "127.0.0.1::9101"

  learner:
    <<: *foresight
    command: ["learner"]
    environment:
      <<: *env
      # run_dir holds weights_version, replay/ (the replay store) and checkpoints/.
      FORESIGHT_LEARNER__RUN_DIR: /data/learner
      # The offline dataset (`docker compose run --rm dataset` writes it). Without a dataset
      # the learner starts only from a checkpoint in run_dir or learner.init_checkpoint.
      FORESIGHT_LEARNER__DATASET_DIR: /datasets/offline
      FORESIGHT_LEARNER__SIGNING_KEY: /keys/learner/learner.key
      FORESIGHT_LEARNER__LABELER_PUBLIC_KEY: /keys/public/labeler.pub
    volumes:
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
    environment:
      <<: *env
      FORESIGHT_LABELER__ANNOTATION_DIR: /annotations
      FORESIGHT_LABELER__SIGNING_KEY: /keys/labeler/labeler.key
    volumes:
      - keys-labeler:/keys/labeler:ro
      # Holds episodes that can't be labeled yet (hold_dir runs/labeler/unlabeled).
      - labeler-state:/data
      - annotations:/annotations:ro
    ports:
      - "127.0.0.1::9102"
    depends_on:
      router: {condition: service_started}
      keys: {condition: service_completed_successfully}

  # Scalable: no container_name, no fixed host port. The actor id is the container's hostname.
  # Each replica keeps its spool (finished episodes not yet acked by the learner) in its own
  # container under /data/spool: `docker kill` + `docker start` (and `restart`, `stop`/`start`)
  # keep it; `down` removes the containers, so let spools drain first (foresight_spool_depth 0).
  actor:
    <<: *foresight
    command: ["actor"]
    environment:
      <<: *env
      FORESIGHT_ACTOR__SPOOL_DIR: /data/spool
      FORESIGHT_ACTOR__LEARNER_PUBLIC_KEY: /keys/public/learner.pub
    volumes:
      - keys-public:/keys/public:ro
    ports:
      - "127.0.0.1::9103"
    depends_on:
      router: {condition: service_started}
      keys: {condition: service_completed_successfully}

  # One-shot: an offline dataset in the `datasets` volume, e.g.
  #   docker compose -f deploy/docker-compose.yml run --rm dataset
  #   DATASET_EXPERT=20 DATASET_AUTONOMOUS=10 docker compose ... run --rm dataset
  dataset:
    <<: *foresight
    profiles: [tools]
    restart: "no"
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

  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0}
    profiles: [observability]
    restart: unless-stopped
    networks: [foresight]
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
    environment:
      # No anonymous viewing. Set GRAFANA_ADMIN_PASSWORD (docs/security.md); a required
      # variable here would stop every compose command, the cluster's too, when it is unset.
      GF_AUTH_ANONYMOUS_ENABLED: "false"
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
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
