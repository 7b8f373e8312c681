# Prometheus on the host (Debian's `prometheus` package) against the containers' published
# metrics ports, for machines where the prometheus image cannot be pulled. The targets live in
# targets.json (file_sd), written by `.ci/deploy-smoke` from `docker compose port`; by hand:
#   docker compose -f deploy/docker-compose.yml port router 9101     # labeler 9102, learner 9104
#   for i in 1 2 3; do docker compose -f deploy/docker-compose.yml port --index $i actor 9103; done
# Run: prometheus --config.file=deploy/prometheus/prometheus-host.yml --storage.tsdb.path=/tmp/p
global:
  scrape_interval: 2s
  evaluation_interval: 2s

rule_files:
  - rules.yml

scrape_configs:
  - job_name: foresight
    # Keep the services' own `service` label (foresight_up, refused messages) as it is.
    honor_labels: true
    file_sd_configs:
      - files: [targets.json]
        refresh_interval: 2s
