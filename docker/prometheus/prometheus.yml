# Prometheus for docker/compose.yaml: scrape /metrics on every graspd replica.
# The replicas are on the host's network, each on its own port, so the targets are addresses
# listed in targets/*.json (file_sd, re-read on change): the compose file mounts
# PROMETHEUS_TARGETS there (docker/prometheus/targets by default: the two default ports).
global:
  scrape_interval: 5s
  evaluation_interval: 15s

scrape_configs:
  - job_name: graspd
    metrics_path: /metrics
    file_sd_configs:
      - files: [/etc/prometheus/targets/*.json]
        refresh_interval: 10s
    # With API keys on (GRASPD_API_KEYS), /metrics needs one:
    # authorization:
    #   type: Bearer
    #   credentials_file: /etc/prometheus/graspd-api-key
