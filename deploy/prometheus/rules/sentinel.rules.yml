# Recording and alert rules for Sentinel. Every expression is on one line (the integration
# test reads them back and runs each against a live demo). Durations in seconds.
groups:
  - name: sentinel-recording
    rules:
      - record: sentinel:scoring_latency_seconds:p99
        expr: histogram_quantile(0.99, sum by (le) (rate(sentinel_agent_scoring_latency_seconds_bucket[1m])))
      - record: sentinel:scoring_latency_seconds:p99_by_robot
        expr: histogram_quantile(0.99, sum by (robot, le) (rate(sentinel_agent_scoring_latency_seconds_bucket[1m])))
      - record: sentinel:alarms_raised:rate5m_by_robot
        expr: sum by (robot) (rate(sentinel_agent_alarms_raised_total[5m]))
      - record: sentinel:model_age_seconds
        expr: time() - max by (robot) (sentinel_agent_model_created_timestamp_seconds)
      - record: sentinel:windows_scored:rate1m
        expr: sum(rate(sentinel_agent_windows_scored_total[1m]))

  - name: sentinel-alerts
    rules:
      - alert: SentinelRobotInAlarm
        expr: max by (robot) (sentinel_agent_alarm_active) == 1
        for: 5s
        labels: { severity: critical }
        annotations:
          summary: "Robot {{ $labels.robot }} is in alarm"
          description: "Its anomaly score stayed above the model threshold; check the per-joint contributions on the robot dashboard."
      - alert: SentinelAgentDown
        expr: up{job="sentinel-agent"} == 0
        for: 1m
        labels: { severity: critical }
        annotations:
          summary: "Agent {{ $labels.instance }} is not scraped"
          description: "Prometheus cannot reach the agent's /metrics for a minute: the robot is not watched."
      - alert: SentinelModelStale
        expr: sentinel:model_age_seconds > 604800 and on (robot) max by (robot) (sentinel_agent_scoring) == 1
        for: 1h
        labels: { severity: warning }
        annotations:
          summary: "Robot {{ $labels.robot }} runs a model older than 7 days"
          description: "Retraining has not produced a newer model for a week."
      - alert: SentinelModelRejected
        expr: sum by (robot, result) (increase(sentinel_agent_model_updates_total{result!="accepted"}[15m])) > 0
        labels: { severity: warning }
        annotations:
          summary: "Robot {{ $labels.robot }} rejected a model ({{ $labels.result }})"
          description: "The agent refused a bundle and keeps scoring with its previous model."
      - alert: SentinelScoringSlow
        expr: sentinel:scoring_latency_seconds:p99_by_robot > 0.001
        for: 5m
        labels: { severity: warning }
        annotations:
          summary: "Scoring p99 on {{ $labels.robot }} is over 1 ms"
          description: "The agent's CPU is contended or the model does not fit the robot's computer."
      - alert: SentinelRetrainingFailing
        expr: increase(sentinel_trainer_training_failures_total[1h]) > 0
        labels: { severity: warning }
        annotations:
          summary: "Trainer {{ $labels.instance }} has failing trainings"
          description: "At least one training failed in the last hour; see the trainer's log."
      - alert: SentinelTrainingQueueGrowing
        expr: sentinel_trainer_queue_length > 5 and delta(sentinel_trainer_queue_length[15m]) > 0
        for: 15m
        labels: { severity: warning }
        annotations:
          summary: "Trainer {{ $labels.instance }} queue keeps growing"
          description: "More robots wait for a training than the trainer finishes; add capacity or raise max_concurrent."
