# Prometheus for a Sentinel fleet.
#   prometheus --config.file=deploy/prometheus/prometheus.yml --storage.tsdb.path=/tmp/sentinel-prometheus
# Static targets are the demo's default ports (trainer :9100, agents :9101-9104). A fleet lists
# its trainers and agents in targets/*.json (file-based discovery: edits are picked up without
# a restart); see deploy/README.md.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - rules/sentinel.rules.yml

scrape_configs:
  - job_name: sentinel-trainer
    static_configs:
      - targets: ["127.0.0.1:9100"]
        labels: { fleet: demo }
    file_sd_configs:
      - files: [targets/trainers.json]
        refresh_interval: 30s
  - job_name: sentinel-agent
    static_configs:
      - targets: ["127.0.0.1:9101", "127.0.0.1:9102", "127.0.0.1:9103", "127.0.0.1:9104"]
        labels: { fleet: demo }
    file_sd_configs:
      - files: [targets/agents.json]
        refresh_interval: 30s
