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
      - alert: SentinelFramesNotStored
        expr: max by (robot) (sentinel_agent_frames_buffered) > 6000 and max by (robot) (delta(sentinel_agent_frames_buffered[10m])) >= 0 and sum by (robot) (increase(sentinel_agent_frames_acknowledged_total[10m])) < sum by (robot) (increase(sentinel_agent_frames_published_total[10m])) / 2
        for: 10m
        labels: { severity: warning }
        annotations:
          summary: "Robot {{ $labels.robot }}: the trainer is not storing what the agent publishes"
          description: "Over a minute of frames waits for an acknowledgement and fewer than half of the frames published in 10 minutes were acknowledged as stored (router, trainer or disk trouble); the agent holds them on disk until its buffer bound drops the oldest."
      - alert: SentinelAgentDroppingFrames
        expr: sum by (robot) (increase(sentinel_agent_frames_dropped_total[15m])) > 0
        labels: { severity: critical }
        annotations:
          summary: "Robot {{ $labels.robot }} dropped frames that were never stored"
          description: "Its buffer was full or held them too long: that data is lost for retraining. Restore the link to the trainer or raise buffer_minutes."
      - alert: SentinelRobotUnmonitorable
        expr: min by (robot) (sentinel_agent_ros2_monitorable) == 0
        for: 1m
        labels: { severity: critical }
        annotations:
          summary: "Robot {{ $labels.robot }} is not monitored: its JointState carries no effort"
          description: "The robot publishes joint positions but no torques (an empty effort[] is legal ROS 2); nothing can be scored until it does. Enable effort in its joint_state_broadcaster or driver."
      - alert: SentinelRos2MessagesRefused
        expr: sum by (robot) (increase(sentinel_agent_ros2_messages_total{result!~"ok|no_effort"}[10m])) > 100 or sum by (robot) (increase(sentinel_agent_ros2_messages_lost_total[10m])) > 100
        labels: { severity: warning }
        annotations:
          summary: "Robot {{ $labels.robot }}: JointState messages refused or lost"
          description: "Over 100 in 10 minutes were malformed, missed a joint of the agent's list, went back in time, overflowed the queue or never arrived (rmw_zenoh sequence numbers); sentinel_agent_ros2_messages_total{result} says which, the agent's log shows the first ones."
      - alert: SentinelTrainerLinkFlapping
        expr: sum by (robot) (increase(sentinel_agent_trainer_link_losses_total[15m])) > 3
        labels: { severity: warning }
        annotations:
          summary: "Robot {{ $labels.robot }} keeps losing the trainer"
          description: "Its agent lost the trainer's subscription more than 3 times in 15 minutes (it holds and resends its frames, so nothing is lost yet). A healthy fleet shows none: look for a router, trainer or network restarting, or a router on a Zenoh TLS link without the fix for eclipse-zenoh/zenoh#2557 (deploy/README.md)."
      - alert: SentinelTrainerQuarantined
        expr: sum by (instance, what) (increase(sentinel_trainer_quarantined_files_total[1h])) > 0
        labels: { severity: warning }
        annotations:
          summary: "Trainer {{ $labels.instance }} moved an unreadable {{ $labels.what }} aside"
          description: "Something on its disk could not be read at start-up and was quarantined; the rest is served. Inspect the quarantine directory."
      - alert: SentinelTrainerRefusedSenders
        expr: sum by (instance) (increase(sentinel_trainer_chunks_refused_total{result=~"wrong_key|not_enrolled"}[10m])) + sum by (instance) (increase(sentinel_trainer_messages_refused_total{reason=~"wrong_key|not_enrolled"}[10m])) > 0
        labels: { severity: warning }
        annotations:
          summary: "Trainer {{ $labels.instance }} refused messages under another robot's key or from robots not enrolled"
          description: "A device on the robot network writes data it may not, or a new robot is missing from [enrollment] robots; the trainer's log names the key and the robot."
      - alert: SentinelCandidateRejected
        expr: sum by (instance, result) (increase(sentinel_trainer_candidate_decisions_total{result!="promoted"}[30m])) > 0
        labels: { severity: warning }
        annotations:
          summary: "Trainer {{ $labels.instance }} rejected a candidate model ({{ $labels.result }})"
          description: "A retrained model failed its shadow period and never alarmed; production keeps its model. `sentinel-trainer rollout status` or the trainer's log says which robot and why."
      - alert: SentinelRolloutPaused
        expr: max by (instance) (sentinel_trainer_rollout_phase{phase="paused"}) == 1
        for: 1m
        labels: { severity: critical }
        annotations:
          summary: "The rollout on trainer {{ $labels.instance }} is paused"
          description: "An error condition (a rejected model, an agent that did not answer, an alarm-rate jump) or an operator paused it, and the failed cohort was rolled back; `sentinel-trainer rollout status` says why, then resume or abort."
      - alert: SentinelTrainerDiskLow
        expr: sentinel_trainer_disk_free_bytes / sentinel_trainer_disk_total_bytes < 0.1
        for: 5m
        labels: { severity: critical }
        annotations:
          summary: "Trainer {{ $labels.instance }} has under 10 % of its disk free"
          description: "Stores grow with every robot's frames; lower retention.max_age_days or max_gib_per_robot, or add space, before writes fail (a failed write abandons its file and the agents keep the chunks until it is stored)."
