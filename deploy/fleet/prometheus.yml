# Prometheus for a couplingdx fleet: scrapes each instance's /metrics (not the load balancer, which would
# answer from either at random).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: couplingdx
    metrics_path: /metrics
    static_configs:
      - targets: ["couplingdx-1:8000", "couplingdx-2:8000"]
