# Prometheus for docker/compose.yaml: scrape /metrics on every graspd replica.
# The compose service name "graspd" resolves to one A record per replica (dns_sd),
# so scaling the service adds targets without editing this file.
global:
  scrape_interval: 5s
  evaluation_interval: 15s

scrape_configs:
  - job_name: graspd
    metrics_path: /metrics
    dns_sd_configs:
      - names: [graspd]
        type: A
        port: 8000
        refresh_interval: 10s
    # With API keys on (GRASPD_API_KEYS), /metrics needs one:
    # authorization:
    #   type: Bearer
    #   credentials_file: /etc/prometheus/graspd-api-key

  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
