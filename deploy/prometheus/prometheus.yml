# Prometheus for a Sentinel fleet. Targets come from files (file-based discovery), so a fleet
# grows by editing targets/*.json, without a restart. The shipped target files point at the
# demo's default ports (trainer :9100, agents :9101-9104).
#   prometheus --config.file=deploy/prometheus/prometheus.yml --storage.tsdb.path=/tmp/sentinel-prometheus
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - rules/sentinel.rules.yml

scrape_configs:
  - job_name: sentinel-trainer
    file_sd_configs:
      - files: [targets/trainers.json]
        refresh_interval: 30s
  - job_name: sentinel-agent
    file_sd_configs:
      - files: [targets/agents.json]
        refresh_interval: 30s
