# Prometheus inside the compose network (profile `observability`). Every foresight service
# serves /metrics on port 9100; DNS service discovery on the compose service names returns one
# A record per container, so every scaled actor (`--scale actor=N`) is scraped.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - rules.yml   # relative to this file: /etc/prometheus/rules.yml in the container

scrape_configs:
  - job_name: foresight
    # Keep the services' own `service` label (foresight_up, refused messages) as it is.
    honor_labels: true
    dns_sd_configs:
      - names: [router, learner, labeler, actor]
        type: A
        port: 9100
        refresh_interval: 5s
    relabel_configs:
      # service = the compose service name that resolved to this address.
      - source_labels: [__meta_dns_name]
        target_label: service
