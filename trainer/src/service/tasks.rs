//! The trainer's background tasks: retention and disk figures, model redelivery, the retrain
//! scheduler asking [`next_trigger`] for every robot, and the dispatcher running trainings.

use super::*;
use sentinel_protocol::clock::unix_now_ns;

/// Every minute: the retention policy on every store, and the disk figures.
pub(super) async fn housekeeping(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(HOUSEKEEPING_TICK);
    let (max_age, max_bytes) = (
        shared.config.retention.max_age(),
        shared.config.retention.max_bytes(),
    );
    loop {
        tick.tick().await;
        let robots: Vec<RobotId> = lock(&shared.stores).keys().cloned().collect();
        for robot in robots {
            let now = std::time::SystemTime::now();
            let outcome = shared
                .with_store(&robot, |s| s.apply_retention(max_age, max_bytes, now))
                .and_then(|r| Ok(r?));
            match outcome {
                Ok(retained) => {
                    shared
                        .metrics
                        .store_files_deleted
                        .inc_by(retained.files_deleted as u64);
                    shared
                        .metrics
                        .store
                        .get_or_create(&Robot::of(&robot))
                        .set(retained.bytes_kept as i64);
                }
                Err(e) => {
                    tracing::warn!(%robot, error = %format!("{e:#}"), "applying the retention policy")
                }
            }
        }
        prune_registry(&shared);
        match rustix::fs::statvfs(&shared.config.data_dir) {
            Ok(fs) => {
                let block = fs.f_frsize.max(1);
                shared
                    .metrics
                    .disk_free
                    .set(fs.f_bavail.saturating_mul(block) as i64);
                shared
                    .metrics
                    .disk_total
                    .set(fs.f_blocks.saturating_mul(block) as i64);
            }
            Err(e) => tracing::warn!(error = %e, "reading the data directory's free space"),
        }
    }
}

/// Deletes old versions' bundles, never an open rollout's rollback target.
fn prune_registry(shared: &Shared) {
    let pinned: Vec<(RobotId, u64)> = lock(&shared.rollout)
        .as_ref()
        .filter(|r| r.is_open())
        .map(|r| {
            r.robots
                .iter()
                .map(|s| (s.robot.clone(), s.before))
                .collect()
        })
        .unwrap_or_default();
    let kept = shared.config.retention.model_versions_kept;
    let outcome = lock(&shared.registry).prune_bundles(kept, |robot, v| {
        pinned.iter().any(|(r, b)| r == robot && *b == v)
    });
    match outcome {
        Ok(pruned) => {
            shared.metrics.model_bundles_deleted.inc_by(pruned.files);
        }
        Err(e) => tracing::warn!(error = %e, "applying the registry's retention"),
    }
}

/// Sends again every model its agent has not answered ([`Deliveries`]), while it is still the
/// robot's current version.
pub(super) async fn redeliver(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(REDELIVERY_TICK);
    loop {
        tick.tick().await;
        let due = lock(&shared.deliveries).due(Instant::now());
        for (robot, version) in due {
            let current = lock(&shared.registry).current_bundle(&robot);
            match current {
                Some((v, bundle)) if v == version => {
                    tracing::info!(%robot, version, "no answer from the agent: sending the model again");
                    shared.metrics.models_redelivered.inc();
                    if let Err(e) = shared.publish(&robot, version, bundle).await {
                        tracing::warn!(%robot, error = %e, "sending a model again");
                    }
                }
                // Superseded (a newer version waits instead) or gone: stop waiting for it.
                _ => lock(&shared.deliveries).answered(&robot, version),
            }
        }
        let unanswered = lock(&shared.deliveries).unanswered();
        shared.metrics.models_unanswered.set(unanswered as i64);
    }
}

/// Checks every robot's triggers ([`next_trigger`]) on every tick.
pub(super) async fn scheduler(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(SCHEDULER_TICK);
    let t = shared.config.triggers.clone();
    let cycle_frames = shared.config.cycle_frames();
    let window = Windowing::for_rate(shared.config.rate_hz).length;
    loop {
        tick.tick().await;
        let robots: Vec<RobotId> = lock(&shared.stores).keys().cloned().collect();
        for robot in robots {
            let schedule = lock(&shared.queue).schedule(&robot);
            // Counting cycles reads the store: only for a robot that waits for a first model.
            let cycles = if schedule.has_model || schedule.is_busy() {
                0
            } else {
                shared
                    .with_store(&robot, |s| s.cycles(cycle_frames, cycle_frames).len())
                    .unwrap_or(0)
            };
            match next_trigger(&schedule, cycles, None, Instant::now(), &t) {
                Next::Wait => continue,
                Next::Train(trigger) => {
                    shared.enqueue(&robot, trigger).ok();
                    continue;
                }
                Next::MeasureDrift => {}
            }
            let Some(model) = lock(&shared.models).get(&robot).cloned() else {
                continue;
            };
            lock(&shared.queue).schedule_mut(&robot).last_drift_check = Some(Instant::now());
            let recent = shared
                .with_store(&robot, |s| {
                    let mut c = s.recent_cycles(cycle_frames, window);
                    let keep = c.len().saturating_sub(t.drift_windows.div_ceil(8).max(1));
                    c.split_off(keep)
                })
                .unwrap_or_default();
            let s2 = shared.clone();
            let windows = t.drift_windows;
            let score = tokio::task::spawn_blocking(move || {
                jobs::drift_score(&model, &recent, windows, &s2.device)
            })
            .await
            .ok()
            .flatten();
            let Some(score) = score else { continue };
            shared
                .metrics
                .drift_score
                .get_or_create(&Robot::of(&robot))
                .set(score as f64);
            let schedule = lock(&shared.queue).schedule(&robot);
            if let Next::Train(trigger) =
                next_trigger(&schedule, 0, Some(score), Instant::now(), &t)
            {
                tracing::info!(%robot, score, bound = t.drift_bound, "drift: recent normal windows score high");
                shared.enqueue(&robot, trigger).ok();
            }
        }
    }
}

/// Takes jobs off the queue, at most `max_concurrent` at a time.
pub(super) async fn dispatcher(shared: Arc<Shared>, workers: Arc<Semaphore>) {
    loop {
        // A permit first, then the job: a job waiting for a worker stays queued (and counted).
        let Ok(permit) = workers.clone().acquire_owned().await else {
            return;
        };
        let job = {
            let mut queue = lock(&shared.queue);
            let job = queue.start_next();
            shared.metrics.queue_length.set(queue.len() as i64);
            job
        };
        let Some((robot, trigger)) = job else {
            drop(permit);
            shared.work.notified().await;
            continue;
        };
        let s = shared.clone();
        tokio::spawn(async move {
            // In a task of its own, so that even a panic ends as a failed training and the
            // robot's schedule is released (never "training" forever).
            let job = {
                let (s, robot) = (s.clone(), robot.clone());
                tokio::spawn(async move { train_and_publish(&s, &robot, trigger).await })
            };
            let result = job
                .await
                .unwrap_or_else(|e| Err(ServiceError::TrainingTask(e.to_string())));
            let trained = result.is_ok();
            match result {
                Ok(Some(model)) => s.set_model(&robot, model),
                // In shadow: it becomes the drift checks' model when promoted.
                Ok(None) => {}
                Err(e) => {
                    s.metrics.training_failures.inc();
                    // Overtaken (a rollout undone, a rollback meanwhile) is the operator's
                    // doing, not a fault: a warning, still counted as a training not published.
                    if matches!(e, ServiceError::Overtaken { .. }) {
                        tracing::warn!(%robot, error = %e, "training not published");
                    } else {
                        tracing::error!(%robot, error = %format!("{e:#}"), "training failed");
                    }
                    s.rollout_training_failed(&robot, format!("{e:#}"));
                }
            }
            lock(&s.queue).finished(&robot, Instant::now(), trained);
            drop(permit);
        });
    }
}

/// Trains a version of `robot` (with the rollout's settings when the rollout is training it)
/// and publishes it: to shadow when `[shadow]` says so, else to production. The model, for
/// drift checks, when it went to production.
async fn train_and_publish(
    shared: &Arc<Shared>,
    robot: &RobotId,
    trigger: Trigger,
) -> Result<Option<Arc<TrainedModel>>, ServiceError> {
    let rollout_settings = shared.rollout_training(robot);
    let config = &match &rollout_settings {
        Some(training) => shared.config.with_training(training)?,
        None => shared.config.clone(),
    };
    let cycle_frames = config.cycle_frames();
    let (mut cycles, joints) = shared.with_store(robot, |s| {
        (
            s.cycles(cycle_frames, cycle_frames),
            s.joints().map(<[String]>::to_vec),
        )
    })?;
    let keep = cycles.len().saturating_sub(config.training.max_cycles);
    let cycles = cycles.split_off(keep);
    // Reserved before training: a rollback meanwhile takes the next number, never this one.
    let version = lock(&shared.registry).reserve(robot)?;
    shared
        .metrics
        .trainings_started
        .get_or_create(&TriggerLabel {
            trigger: trigger.name(),
        })
        .inc();
    shared.metrics.trainings_running.inc();
    let trigger = if rollout_settings.is_some() {
        Trigger::Rollout
    } else {
        trigger
    };
    tracing::info!(%robot, version, cycles = cycles.len(), trigger = trigger.name(), "training");
    let started = Instant::now();
    let s = shared.clone();
    let r = robot.clone();
    let settings = config.clone();
    let published = jobs::on_training_thread(config.training.nice, move || {
        jobs::train_version(
            &r, version, trigger, &cycles, joints, &settings, &s.key, &s.device,
        )
    })
    .await;
    shared.metrics.trainings_running.dec();
    let published = published
        .ok_or_else(|| ServiceError::TrainingTask("the training thread panicked".into()))??;
    shared
        .metrics
        .training_duration
        .observe(started.elapsed().as_secs_f64());
    if rollout_settings.is_some() && !shared.rollout_trained(robot, version) {
        return Err(ServiceError::Overtaken {
            version,
            why: "trained for a rollout step undone meanwhile",
        });
    }
    // A robot running a model gets the new one in shadow first; a first model has nothing to
    // be compared with.
    // (One older than the current version, overtaken by a rollback, takes the production
    // path below, which keeps it unpublished.)
    let current = lock(&shared.registry).robot(robot).and_then(|r| r.current);
    let to_shadow = config.shadow.for_robot(robot).enabled
        && current.is_some_and(|c| c < version)
        && trigger != Trigger::First;
    if to_shadow {
        lock(&shared.registry).add_candidate(
            robot,
            published.record.clone(),
            &published.bundle,
            unix_now_ns(),
        )?;
        shared
            .metrics
            .rollout
            .candidate_version
            .get_or_create(&Robot::of(robot))
            .set(version as i64);
        shared
            .publish_candidate(robot, version, published.bundle)
            .await?;
        tracing::info!(%robot, version, threshold = published.record.threshold, "candidate in shadow");
        return Ok(None);
    }
    let current = lock(&shared.registry).add(robot, published.record.clone(), &published.bundle)?;
    if !current {
        // A rollback published a higher version while this one trained; agents only move up.
        return Err(ServiceError::Overtaken {
            version,
            why: "superseded during its training",
        });
    }
    shared.note_current(robot, version, published.record.created_at_ns);
    shared.publish(robot, version, published.bundle).await?;
    tracing::info!(
        %robot,
        version,
        seconds = started.elapsed().as_secs_f32(),
        threshold = published.record.threshold,
        "model published"
    );
    Ok(Some(Arc::new(published.model)))
}
