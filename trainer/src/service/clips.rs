//! The clip maker: every alarm raised waits until its robot's frames reach past the clip's end
//! (or `[clips] wait_s` passes), then its clip is made off the async threads
//! ([`crate::clips::build()`]) and stored ([`crate::clips::ClipStore`]); served to operators by
//! the `clips` queryable and over HTTP next to /metrics.

use sentinel_protocol::{AlarmEvent, ModelBundle};

use super::*;
use crate::clips::{self, ClipInfo, ClipStore};

/// How often pending clips are looked at.
const CLIP_TICK: Duration = Duration::from_secs(1);
/// At most this many alarms wait for their clip at once (a storm of alarms from one robot
/// must not grow the trainer's memory); further ones are counted as failed.
pub(super) const MAX_PENDING_CLIPS: usize = 1000;

/// An alarm waiting for the frames after its onset.
pub(super) struct PendingClip {
    alarm: AlarmEvent,
    since: Instant,
}

/// Why a clip was not made.
#[derive(Debug, thiserror::Error)]
enum ClipFailure {
    #[error("no frames around the alarm are in memory (stored before a restart, or never)")]
    NoFrames,
    #[error("the bundle of v{version}: {detail}")]
    Bundle { version: u64, detail: String },
    #[error(transparent)]
    Build(#[from] clips::ClipError),
    #[error(transparent)]
    Store(#[from] clips::ClipStoreError),
}

impl ClipFailure {
    fn label(&self) -> &'static str {
        match self {
            ClipFailure::NoFrames => "no_frames",
            ClipFailure::Bundle { .. } => "bundle",
            ClipFailure::Build(e) => e.label(),
            ClipFailure::Store(_) => "write",
        }
    }
}

impl Shared {
    /// Queues the clip of a raised alarm.
    pub(super) fn clip_alarm(&self, alarm: &AlarmEvent) {
        if self.clips.is_none() {
            return;
        }
        let mut pending = lock(&self.pending_clips);
        if pending.len() >= MAX_PENDING_CLIPS {
            self.metrics
                .clips
                .clip_failures
                .get_or_create(&crate::metrics::ClipFailure { reason: "backlog" })
                .inc();
            return;
        }
        pending.push(PendingClip {
            alarm: alarm.clone(),
            since: Instant::now(),
        });
    }

    /// The pending clips whose frames are in (or whose wait is over), taken off the queue.
    fn due_clips(&self) -> Vec<PendingClip> {
        let settings = &self.config.clips;
        let after_ns = (settings.after_s * 1e9) as u64;
        let wait = Duration::from_secs_f64(settings.wait_s);
        let mut pending = lock(&self.pending_clips);
        let (due, waiting): (Vec<PendingClip>, Vec<PendingClip>) =
            std::mem::take(&mut *pending).into_iter().partition(|p| {
                let newest = lock(&self.stores)
                    .get(&p.alarm.robot)
                    .and_then(|s| s.newest_frame_ns());
                p.since.elapsed() >= wait
                    || newest.is_some_and(|t| t >= p.alarm.window_end_ns.saturating_add(after_ns))
            });
        *pending = waiting;
        due
    }

    /// Makes and stores one alarm's clip.
    fn make_clip(&self, alarm: &AlarmEvent) -> Result<(ClipInfo, Vec<ClipInfo>), ClipFailure> {
        let settings = &self.config.clips;
        let from = alarm
            .window_start_ns
            .saturating_sub((settings.before_s * 1e9) as u64);
        let to = alarm
            .window_end_ns
            .saturating_add((settings.after_s * 1e9) as u64);
        let frames = lock(&self.stores)
            .get(&alarm.robot)
            .and_then(|s| s.clip_frames(alarm.window_end_ns, from, to))
            .ok_or(ClipFailure::NoFrames)?;
        let version = alarm.model_version;
        let bundle_failure = |detail: String| ClipFailure::Bundle { version, detail };
        let bytes = lock(&self.registry)
            .bundle(&alarm.robot, version)
            .map_err(|e| bundle_failure(e.to_string()))?;
        let bundle = ModelBundle::from_bytes(&bytes)
            .and_then(|b| b.verify(&self.trusted, &Default::default()))
            .map_err(|e| bundle_failure(e.to_string()))?;
        let clip = clips::build(alarm, &bundle, &frames)?;
        let store = self.clips.as_ref().ok_or(ClipFailure::NoFrames)?;
        Ok(store.write(alarm, &clip.bytes)?)
    }
}

type Made = Result<(ClipInfo, Vec<ClipInfo>), ClipFailure>;

/// Makes one pending clip, timed.
fn make_timed(shared: &Shared, pending: &PendingClip) -> (Made, Duration) {
    let started = std::time::Instant::now();
    let made = shared.make_clip(&pending.alarm);
    (made, started.elapsed())
}

/// Counts and logs what became of one pending clip (`took`: making and storing it).
fn settle(shared: &Shared, pending: &PendingClip, (made, took): (Made, Duration)) {
    let robot = &pending.alarm.robot;
    let m = &shared.metrics.clips;
    match made {
        Ok((info, deleted)) => {
            // Deletions first: whoever sees the clip counted sees what it displaced.
            for gone in &deleted {
                m.deleted(gone);
            }
            m.kept(&info);
            m.clip_delay.observe(pending.since.elapsed().as_secs_f64());
            m.clips_made.inc();
            tracing::info!(%robot, clip = %info.name, bytes = info.bytes, took_ms = took.as_secs_f64() * 1e3, "alarm clip stored");
        }
        Err(failure) => {
            m.clip_failures
                .get_or_create(&crate::metrics::ClipFailure {
                    reason: failure.label(),
                })
                .inc();
            tracing::warn!(%robot, window_end_ns = pending.alarm.window_end_ns, error = %failure, "no clip for this alarm");
        }
    }
    if let Some(Ok(all)) = shared.clips.as_ref().map(ClipStore::list_all) {
        note_store_bytes(shared, &all);
    }
}

/// Every [`CLIP_TICK`]: the clips due are made, one at a time on a blocking thread.
pub(super) async fn clip_maker(shared: Arc<Shared>) {
    let mut tick = tokio::time::interval(CLIP_TICK);
    loop {
        tick.tick().await;
        for pending in shared.due_clips() {
            let s = shared.clone();
            match tokio::task::spawn_blocking(move || {
                let made = make_timed(&s, &pending);
                (pending, made)
            })
            .await
            {
                Ok((pending, made)) => settle(&shared, &pending, made),
                Err(e) => tracing::error!(error = %e, "the clip maker's thread failed"),
            }
        }
    }
}

/// At shutdown: every alarm still waiting gets its clip now, with the frames that came, so a
/// stopped trainer leaves no alarm without its evidence.
pub(super) fn make_pending_clips_now(shared: &Shared) {
    let pending = std::mem::take(&mut *lock(&shared.pending_clips));
    for p in pending {
        let made = make_timed(shared, &p);
        settle(shared, &p, made);
    }
}

fn note_store_bytes(shared: &Shared, all: &[ClipInfo]) {
    shared
        .metrics
        .clips
        .clip_store
        .set(all.iter().map(|c| c.bytes).sum::<u64>() as i64);
}

/// The annotation series of the clips already on disk when the trainer starts.
pub(super) fn restore_clip_series(shared: &Shared) {
    if let Some(Ok(all)) = shared.clips.as_ref().map(|s| s.list_all()) {
        for info in &all {
            shared.metrics.clips.kept(info);
        }
        note_store_bytes(shared, &all);
    }
}

/// `/clips` (every robot's, JSON), `/clips/{robot}` (one robot's) and
/// `/clips/{robot}/{name}` (the MCAP file), read-only; without a clip store, 404s.
pub(super) fn http_routes(store: Option<ClipStore>) -> axum::Router {
    use axum::extract::Path;
    use axum::http::{header, StatusCode};
    use axum::response::{IntoResponse, Response};
    use axum::routing::get;

    fn listing(clips: Result<Vec<ClipInfo>, clips::ClipStoreError>) -> Response {
        match clips {
            Ok(clips) => {
                let entries: Vec<serde_json::Value> = clips
                    .iter()
                    .map(|c| {
                        serde_json::json!({
                            "robot": c.robot,
                            "name": c.name,
                            "window_end_ns": c.window_end_ns,
                            "model_version": c.model_version,
                            "bytes": c.bytes,
                            "url": format!("/clips/{}/{}", c.robot, c.name),
                        })
                    })
                    .collect();
                let body = serde_json::to_string(&entries).unwrap_or_default();
                ([(header::CONTENT_TYPE, "application/json")], body).into_response()
            }
            Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
        }
    }
    let Some(store) = store else {
        return axum::Router::new();
    };
    let all = store.clone();
    let one = store.clone();
    axum::Router::new()
        .route(
            "/clips",
            get(move || async move { listing(all.list_all()) }),
        )
        .route(
            "/clips/{robot}",
            get(move |Path(robot): Path<String>| async move {
                match RobotId::new(&robot) {
                    Ok(robot) => listing(one.list(&robot)),
                    Err(e) => (StatusCode::BAD_REQUEST, e.to_string()).into_response(),
                }
            }),
        )
        .route(
            "/clips/{robot}/{name}",
            get(
                move |Path((robot, name)): Path<(String, String)>| async move {
                    let robot = match RobotId::new(&robot) {
                        Ok(robot) => robot,
                        Err(e) => return (StatusCode::BAD_REQUEST, e.to_string()).into_response(),
                    };
                    match store.read(&robot, &name) {
                        Ok(bytes) => (
                            [
                                (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
                                (
                                    header::CONTENT_DISPOSITION,
                                    format!("attachment; filename=\"{robot}-{name}\""),
                                ),
                            ],
                            bytes,
                        )
                            .into_response(),
                        Err(e @ clips::ClipStoreError::BadName(_)) => {
                            (StatusCode::BAD_REQUEST, e.to_string()).into_response()
                        }
                        Err(e @ clips::ClipStoreError::NotFound { .. }) => {
                            (StatusCode::NOT_FOUND, e.to_string()).into_response()
                        }
                        Err(e) => {
                            (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response()
                        }
                    }
                },
            ),
        )
}
