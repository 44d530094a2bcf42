# promtool test rules rules/sentinel.rules.test.yml  (run by scripts/test.sh)
rule_files:
  - sentinel.rules.yml
evaluation_interval: 5s

tests:
  - name: robot in alarm
    interval: 5s
    input_series:
      - series: 'sentinel_agent_alarm_active{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '0 0 1 1 1 1'
      - series: 'sentinel_agent_alarm_active{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '0 0 0 0 0 0'
    alert_rule_test:
      - eval_time: 5s
        alertname: SentinelRobotInAlarm
        exp_alerts: []
      - eval_time: 20s
        alertname: SentinelRobotInAlarm
        exp_alerts:
          - exp_labels: { severity: critical, robot: arm-01 }
            exp_annotations:
              summary: "Robot arm-01 is in alarm"
              description: "Its anomaly score stayed above the model threshold; check the per-joint contributions on the robot dashboard."

  - name: agent down
    interval: 15s
    input_series:
      - series: 'up{job="sentinel-agent",instance="a:9101"}'
        values: '1 0 0 0 0 0 0'
    alert_rule_test:
      - eval_time: 30s
        alertname: SentinelAgentDown
        exp_alerts: []
      - eval_time: 90s
        alertname: SentinelAgentDown
        exp_alerts:
          - exp_labels: { severity: critical, job: sentinel-agent, instance: "a:9101" }
            exp_annotations:
              summary: "Agent a:9101 is not scraped"
              description: "Prometheus cannot reach the agent's /metrics for a minute: the robot is not watched."

  - name: stale model
    interval: 1m
    input_series:
      # created 7 days and 2 hours before the test's t=0: stale from the start, firing after 1h
      - series: 'sentinel_agent_model_created_timestamp_seconds{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '-612000+0x180'
      - series: 'sentinel_agent_scoring{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '1+0x180'
      # a fresh model on arm-02 never fires
      - series: 'sentinel_agent_model_created_timestamp_seconds{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '0+0x180'
      - series: 'sentinel_agent_scoring{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '1+0x180'
    alert_rule_test:
      - eval_time: 30m
        alertname: SentinelModelStale
        exp_alerts: []
      - eval_time: 2h
        alertname: SentinelModelStale
        exp_alerts:
          - exp_labels: { severity: warning, robot: arm-01 }
            exp_annotations:
              summary: "Robot arm-01 runs a model older than 7 days"
              description: "Retraining has not produced a newer model for a week."

  - name: rejected model
    interval: 1m
    input_series:
      - series: 'sentinel_agent_model_updates_total{robot="arm-02",result="bad_signature",instance="a:9102",job="sentinel-agent"}'
        values: '0 0 0 1 1 1'
      - series: 'sentinel_agent_model_updates_total{robot="arm-02",result="accepted",instance="a:9102",job="sentinel-agent"}'
        values: '1 2 3 4 5 6'
    alert_rule_test:
      - eval_time: 2m
        alertname: SentinelModelRejected
        exp_alerts: []
      - eval_time: 4m
        alertname: SentinelModelRejected
        exp_alerts:
          - exp_labels: { severity: warning, robot: arm-02, result: bad_signature }
            exp_annotations:
              summary: "Robot arm-02 rejected a model (bad_signature)"
              description: "The agent refused a bundle and keeps scoring with its previous model."

  - name: slow scoring
    interval: 15s
    input_series:
      # 2 windows/s per robot; arm-01 scores everything between 2.5 and 5 ms, arm-02 under 0.25 ms
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-01",le="0.00025",instance="a:9101",job="sentinel-agent"}'
        values: '0+0x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-01",le="0.001",instance="a:9101",job="sentinel-agent"}'
        values: '0+0x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-01",le="0.005",instance="a:9101",job="sentinel-agent"}'
        values: '0+30x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-01",le="+Inf",instance="a:9101",job="sentinel-agent"}'
        values: '0+30x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-02",le="0.00025",instance="a:9102",job="sentinel-agent"}'
        values: '0+30x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-02",le="0.001",instance="a:9102",job="sentinel-agent"}'
        values: '0+30x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-02",le="0.005",instance="a:9102",job="sentinel-agent"}'
        values: '0+30x60'
      - series: 'sentinel_agent_scoring_latency_seconds_bucket{robot="arm-02",le="+Inf",instance="a:9102",job="sentinel-agent"}'
        values: '0+30x60'
    alert_rule_test:
      - eval_time: 3m
        alertname: SentinelScoringSlow
        exp_alerts: []
      - eval_time: 10m
        alertname: SentinelScoringSlow
        exp_alerts:
          - exp_labels: { severity: warning, robot: arm-01 }
            exp_annotations:
              summary: "Scoring p99 on arm-01 is over 1 ms"
              description: "The agent's CPU is contended or the model does not fit the robot's computer."

  - name: failing retraining
    interval: 5m
    input_series:
      - series: 'sentinel_trainer_training_failures_total{instance="t:9100",job="sentinel-trainer"}'
        values: '0 0 0 1 1 1'
    alert_rule_test:
      - eval_time: 10m
        alertname: SentinelRetrainingFailing
        exp_alerts: []
      - eval_time: 20m
        alertname: SentinelRetrainingFailing
        exp_alerts:
          - exp_labels: { severity: warning, instance: "t:9100", job: sentinel-trainer }
            exp_annotations:
              summary: "Trainer t:9100 has failing trainings"
              description: "At least one training failed in the last hour; see the trainer's log."

  - name: growing queue
    interval: 1m
    input_series:
      - series: 'sentinel_trainer_queue_length{instance="t:9100",job="sentinel-trainer"}'
        values: '0+1x60'
    alert_rule_test:
      - eval_time: 10m
        alertname: SentinelTrainingQueueGrowing
        exp_alerts: []
      - eval_time: 40m
        alertname: SentinelTrainingQueueGrowing
        exp_alerts:
          - exp_labels: { severity: warning, instance: "t:9100", job: sentinel-trainer }
            exp_annotations:
              summary: "Trainer t:9100 queue keeps growing"
              description: "More robots wait for a training than the trainer finishes; add capacity or raise max_concurrent."

  - name: recording rules
    interval: 1m
    input_series:
      - series: 'sentinel_agent_alarms_raised_total{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '0+6x10'
    promql_expr_test:
      - expr: sentinel:alarms_raised:rate5m_by_robot
        eval_time: 10m
        exp_samples:
          - labels: 'sentinel:alarms_raised:rate5m_by_robot{robot="arm-01"}'
            value: 0.1

  - name: frames published but not stored
    interval: 1m
    input_series:
      # arm-01: 3000 frames a minute published, none acknowledged; the buffer grows.
      - series: 'sentinel_agent_frames_published_total{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '0+3000x40'
      - series: 'sentinel_agent_frames_acknowledged_total{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '0+0x40'
      - series: 'sentinel_agent_frames_buffered{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '0+3000x40'
      # arm-02: everything acknowledged, a steady few seconds in flight.
      - series: 'sentinel_agent_frames_published_total{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '0+3000x40'
      - series: 'sentinel_agent_frames_acknowledged_total{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '0+3000x40'
      - series: 'sentinel_agent_frames_buffered{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '100+0x40'
    alert_rule_test:
      - eval_time: 5m
        alertname: SentinelFramesNotStored
        exp_alerts: []
      - eval_time: 25m
        alertname: SentinelFramesNotStored
        exp_alerts:
          - exp_labels: { severity: warning, robot: arm-01 }
            exp_annotations:
              summary: "Robot arm-01: the trainer is not storing what the agent publishes"
              description: "Over a minute of frames waits for an acknowledgement and fewer than half of the frames published in 10 minutes were acknowledged as stored (router, trainer or disk trouble); the agent holds them on disk until its buffer bound drops the oldest."

  - name: frames dropped
    interval: 1m
    input_series:
      - series: 'sentinel_agent_frames_dropped_total{robot="arm-01",instance="a:9101",job="sentinel-agent"}'
        values: '0 0 0 50 50 50'
      - series: 'sentinel_agent_frames_dropped_total{robot="arm-02",instance="a:9102",job="sentinel-agent"}'
        values: '0 0 0 0 0 0'
    alert_rule_test:
      - eval_time: 2m
        alertname: SentinelAgentDroppingFrames
        exp_alerts: []
      - eval_time: 4m
        alertname: SentinelAgentDroppingFrames
        exp_alerts:
          - exp_labels: { severity: critical, robot: arm-01 }
            exp_annotations:
              summary: "Robot arm-01 dropped frames that were never stored"
              description: "Its buffer was full or held them too long: that data is lost for retraining. Restore the link to the trainer or raise buffer_minutes."

  - name: a ROS 2 robot without effort
    interval: 1m
    input_series:
      - series: 'sentinel_agent_ros2_monitorable{robot="arm-09",instance="a:9109",job="sentinel-agent"}'
        values: '1 1 0 0 0 0'
      - series: 'sentinel_agent_ros2_monitorable{robot="arm-10",instance="a:9110",job="sentinel-agent"}'
        values: '1 1 1 1 1 1'
    alert_rule_test:
      - eval_time: 2m
        alertname: SentinelRobotUnmonitorable
        exp_alerts: []
      - eval_time: 4m
        alertname: SentinelRobotUnmonitorable
        exp_alerts:
          - exp_labels: { severity: critical, robot: arm-09 }
            exp_annotations:
              summary: "Robot arm-09 is not monitored: its JointState carries no effort"
              description: "The robot publishes joint positions but no torques (an empty effort[] is legal ROS 2); nothing can be scored until it does. Enable effort in its joint_state_broadcaster or driver."

  - name: ROS 2 messages refused or lost
    interval: 1m
    input_series:
      - series: 'sentinel_agent_ros2_messages_total{robot="arm-09",result="missing_joint",instance="a:9109",job="sentinel-agent"}'
        values: '0 0 500 1000 1000 1000'
      - series: 'sentinel_agent_ros2_messages_total{robot="arm-09",result="ok",instance="a:9109",job="sentinel-agent"}'
        values: '0 6000 12000 18000 24000 30000'
      - series: 'sentinel_agent_ros2_messages_lost_total{robot="arm-10",instance="a:9110",job="sentinel-agent"}'
        values: '0 5 10 15 20 25'
    alert_rule_test:
      - eval_time: 1m
        alertname: SentinelRos2MessagesRefused
        exp_alerts: []
      - eval_time: 3m
        alertname: SentinelRos2MessagesRefused
        exp_alerts:
          - exp_labels: { severity: warning, robot: arm-09 }
            exp_annotations:
              summary: "Robot arm-09: JointState messages refused or lost"
              description: "Over 100 in 10 minutes were malformed, missed a joint of the agent's list, went back in time, overflowed the queue or never arrived (rmw_zenoh sequence numbers); sentinel_agent_ros2_messages_total{result} says which, the agent's log shows the first ones."

  - name: an agent keeps losing the trainer
    interval: 1m
    input_series:
      - series: 'sentinel_agent_trainer_link_losses_total{robot="arm-03",instance="a:9103",job="sentinel-agent"}'
        values: '0 1 2 3 4 5 6'
      - series: 'sentinel_agent_trainer_link_losses_total{robot="arm-04",instance="a:9104",job="sentinel-agent"}'
        values: '0 1 1 1 1 1 1'
    alert_rule_test:
      - eval_time: 2m
        alertname: SentinelTrainerLinkFlapping
        exp_alerts: []
      - eval_time: 6m
        alertname: SentinelTrainerLinkFlapping
        exp_alerts:
          - exp_labels: { severity: warning, robot: arm-03 }
            exp_annotations:
              summary: "Robot arm-03 keeps losing the trainer"
              description: "Its agent lost the trainer's subscription more than 3 times in 15 minutes (it holds and resends its frames, so nothing is lost yet). A healthy fleet shows none: look for a router, trainer or network restarting, or a router on a Zenoh TLS link without the fix for eclipse-zenoh/zenoh#2557 (deploy/README.md)."

  - name: trainer quarantined a file
    interval: 1m
    input_series:
      - series: 'sentinel_trainer_quarantined_files_total{what="registry",instance="t:9200",job="sentinel-trainer"}'
        values: '0 1 1 1'
      - series: 'sentinel_trainer_quarantined_files_total{what="store_file",instance="t:9200",job="sentinel-trainer"}'
        values: '0 0 0 0'
    alert_rule_test:
      - eval_time: 0m
        alertname: SentinelTrainerQuarantined
        exp_alerts: []
      - eval_time: 2m
        alertname: SentinelTrainerQuarantined
        exp_alerts:
          - exp_labels: { severity: warning, instance: "t:9200", what: registry }
            exp_annotations:
              summary: "Trainer t:9200 moved an unreadable registry aside"
              description: "Something on its disk could not be read at start-up and was quarantined; the rest is served. Inspect the quarantine directory."

  - name: trainer refused senders
    interval: 1m
    input_series:
      - series: 'sentinel_trainer_chunks_refused_total{instance="t:9200",result="wrong_key"}'
        values: '0+0x30'
      - series: 'sentinel_trainer_chunks_refused_total{instance="t:9200",result="duplicate"}'
        values: '0 5 10 15+0x27'
      - series: 'sentinel_trainer_messages_refused_total{instance="t:9200",kind="ack",reason="wrong_key"}'
        values: '0+0x10 1+0x20'
    alert_rule_test:
      - eval_time: 5m
        alertname: SentinelTrainerRefusedSenders
        exp_alerts: []
      - eval_time: 12m
        alertname: SentinelTrainerRefusedSenders
        exp_alerts:
          - exp_labels: { severity: warning, instance: "t:9200" }
            exp_annotations:
              summary: "Trainer t:9200 refused messages under another robot's key or from robots not enrolled"
              description: "A device on the robot network writes data it may not, or a new robot is missing from [enrollment] robots; the trainer's log names the key and the robot."

  - name: trainer disk low
    interval: 1m
    input_series:
      - series: 'sentinel_trainer_disk_total_bytes{instance="t:9200",job="sentinel-trainer"}'
        values: '1000+0x20'
      - series: 'sentinel_trainer_disk_free_bytes{instance="t:9200",job="sentinel-trainer"}'
        values: '200 150 90+0x18'
    alert_rule_test:
      - eval_time: 3m
        alertname: SentinelTrainerDiskLow
        exp_alerts: []
      - eval_time: 10m
        alertname: SentinelTrainerDiskLow
        exp_alerts:
          - exp_labels: { severity: critical, instance: "t:9200", job: sentinel-trainer }
            exp_annotations:
              summary: "Trainer t:9200 has under 10 % of its disk free"
              description: "Stores grow with every robot's frames; lower retention.max_age_days or max_gib_per_robot, or add space, before writes fail (a failed write abandons its file and the agents keep the chunks until it is stored)."

  - name: candidate rejected
    interval: 1m
    input_series:
      - series: 'sentinel_trainer_candidate_decisions_total{instance="t:9200",result="promoted"}'
        values: '0 1 2 3+0x40'
      - series: 'sentinel_trainer_candidate_decisions_total{instance="t:9200",result="false_alarms"}'
        values: '0+0x10 1+0x30'
    alert_rule_test:
      - eval_time: 5m
        alertname: SentinelCandidateRejected
        exp_alerts: []
      - eval_time: 15m
        alertname: SentinelCandidateRejected
        exp_alerts:
          - exp_labels: { severity: warning, instance: "t:9200", result: false_alarms }
            exp_annotations:
              summary: "Trainer t:9200 rejected a candidate model (false_alarms)"
              description: "A retrained model failed its shadow period and never alarmed; production keeps its model. `sentinel-trainer rollout status` or the trainer's log says which robot and why."

  - name: rollout paused
    interval: 1m
    input_series:
      - series: 'sentinel_trainer_rollout_phase{instance="t:9200",phase="running"}'
        values: '1 1 1 0+0x10'
      - series: 'sentinel_trainer_rollout_phase{instance="t:9200",phase="paused"}'
        values: '0 0 0 1+0x10'
    alert_rule_test:
      - eval_time: 3m
        alertname: SentinelRolloutPaused
        exp_alerts: []
      - eval_time: 6m
        alertname: SentinelRolloutPaused
        exp_alerts:
          - exp_labels: { severity: critical, instance: "t:9200" }
            exp_annotations:
              summary: "The rollout on trainer t:9200 is paused"
              description: "An error condition (a rejected model, an agent that did not answer, an alarm-rate jump) or an operator paused it, and the failed cohort was rolled back; `sentinel-trainer rollout status` says why, then resume or abort."
