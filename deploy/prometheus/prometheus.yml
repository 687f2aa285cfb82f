# Prometheus for deploy/compose.yaml: scrapes diar-server's /metrics on its metrics port.
# scripts/check_deploy.sh runs this same job against a local server (1 s interval).
global:
  scrape_interval: 5s
  evaluation_interval: 15s

rule_files:
  - alerts.yml

scrape_configs:
  - job_name: diar-server
    metrics_path: /metrics
    static_configs:
      - targets: ["diar-server:9464"]
