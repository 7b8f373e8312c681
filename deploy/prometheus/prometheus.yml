# Prometheus inside the compose network (profile `observability`). Each foresight service serves
# /metrics on its default metrics.listen port (router 9101, labeler 9102, actor 9103, learner
# 9104); DNS service discovery on the compose service names returns one A record per container,
# so every scaled actor (`--scale actor=N`) is scraped.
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
      - {names: [router], type: A, port: 9101, refresh_interval: 5s}
      - {names: [labeler], type: A, port: 9102, refresh_interval: 5s}
      - {names: [actor], type: A, port: 9103, refresh_interval: 5s}
      - {names: [learner], type: A, port: 9104, refresh_interval: 5s}
    relabel_configs:
      # service = the compose service name that resolved to this address.
      - source_labels: [__meta_dns_name]
        target_label: service
