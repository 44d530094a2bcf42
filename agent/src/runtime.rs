//! The running agent: a hot scoring thread plus Zenoh tasks.
//!
//! ```text
//! source ─► validate ─► window ─► score ─► hysteresis ─► alarm task ─► zenoh (express)
//!              │                    ▲
//!              └─► chunker ─► uplink task (offline buffer) ─► zenoh torque key
//!                                   │
//! zenoh bundle key ─► update task (verify, lay out, persist) ─┘ swap between two windows
//! ```
//! The hot thread never waits on the network: it starts before any network exists (with the
//! stored model, if there is one), hands chunks and alarms to tasks over channels and picks up
//! a new scorer with a non-blocking receive before each window, so a model swap happens
//! between two windows and no window is missed or scored twice. What the thread does per frame
//! is [`ScoringCore`](crate::scoring::ScoringCore)'s (driven by `hot_loop`), what the
//! network tasks do is `link`'s (the session is opened there, in the background, for as long as
//! it takes): this module checks the config, resumes the stored model and starts both.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc as std_mpsc, Arc, Mutex, OnceLock};
use std::time::Duration;

use anyhow::{anyhow, Context};
use prometheus_client::registry::Registry;
use sentinel_protocol::clock::unix_now_ns;
use sentinel_protocol::{AlarmEvent, TorqueChunk, TrustedKeys};
use sentinel_telemetry::{allocator, MetricsServer, SharedRegistry};
use tokio::sync::{mpsc, watch};

use crate::config::{AgentConfig, SourceConfig};
use crate::hot_loop::HotLoop;
use crate::link::shadow::NOTE_QUEUE;
use crate::link::uplink::Holding;
use crate::link::{self, Links};
use crate::live::LiveView;
use crate::metrics::AgentMetrics;
use crate::model_store::ModelStore;
use crate::scoring::{CandidateChange, Observer};
use crate::shadow::ShadowNote;
use crate::source::{self, Ros2Metrics, SimControl, SourceContext};
use crate::spill::Spill;
use crate::update::{self, Compatibility, LoadedModel};

/// Where, inside the model directory, chunks wait on disk for the trainer's acknowledgement.
pub const SPILL_DIR: &str = "outbox";

/// Handles for whoever runs the agent in-process.
#[derive(Debug, Clone, Default)]
pub struct AgentHooks {
    /// Steers the simulated robot (faults, wear).
    pub sim: SimControl,
    /// Live figures.
    pub view: Arc<LiveView>,
}

/// Runs an agent until `shutdown` turns true or its source ends.
pub async fn run(
    config: AgentConfig,
    hooks: AgentHooks,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<()> {
    config.validate()?;
    let trusted = TrustedKeys::from_hex(&config.trusted_keys)?;
    if trusted.is_empty() {
        tracing::warn!("no trusted trainer keys: every model bundle will be rejected");
    }
    let compat = compatibility(&config);
    let store = ModelStore::open(&config.model_dir)?;

    let mut registry = Registry::default();
    let metrics = AgentMetrics::register(&mut registry, &config.robot);
    let ros2_metrics = matches!(config.source, SourceConfig::Ros2(_))
        .then(|| Ros2Metrics::register(&mut registry, &config.robot));
    let _server = serve_metrics(&config, Arc::new(Mutex::new(registry)), &hooks.view).await?;

    // The last good model, if any: the agent resumes scoring before it reaches anyone.
    let current_version = Arc::new(AtomicU64::new(0));
    let (swap_tx, swap_rx) = std_mpsc::channel::<LoadedModel>();
    let version_floor = resume_stored_model(&store, &trusted, &compat, &current_version, &swap_tx)?;

    let zenoh_config = config.zenoh.to_config()?;
    let stop = Arc::new(AtomicBool::new(false));
    let (chunk_tx, chunk_rx) = mpsc::unbounded_channel::<TorqueChunk>();
    let (alarm_tx, alarm_rx) = mpsc::unbounded_channel::<AlarmEvent>();
    let (candidate_tx, candidate_rx) = std_mpsc::channel::<CandidateChange>();
    let (note_tx, note_rx) = mpsc::channel::<ShadowNote>(NOTE_QUEUE);

    // Scoring first: the hot thread runs from here on, whatever the network does.
    let opened = source::open(
        &config.source,
        &SourceContext {
            robot: &config.robot,
            rate: config.rate_hz,
            inputs: &config.inputs.channels(),
            start_ns: unix_now_ns(),
            control: hooks.sim.clone(),
            ros2: ros2_metrics.clone().map(|m| (m, hooks.view.clone())),
        },
    )?;
    let hot = HotLoop {
        joints: compat.joints.clone(),
        config: config.clone(),
        observer: Observer::new(metrics.clone(), hooks.view.clone())
            .with_stamp_to_score(ros2_metrics.map(|m| m.stamp_to_score)),
        metrics: metrics.clone(),
        stop: stop.clone(),
        chunks: chunk_tx,
        alarms: alarm_tx,
        swaps: swap_rx,
        candidates: candidate_rx,
        shadow_notes: note_tx,
    };
    let frames = opened.frames;
    let hot = std::thread::Builder::new()
        .name(format!("score-{}", config.robot))
        .spawn(move || hot.run(frames))?;

    let links = Links {
        zenoh_config,
        chunks: chunk_rx,
        holding: Holding {
            max_frames: config.buffer_frames() as u64,
            max_age_ns: (config.buffer_max_age_s * 1e9) as u64,
            spill: open_spill(&config),
        },
        alarms: alarm_rx,
        shadow_notes: note_rx,
        trusted,
        compat,
        store,
        version_floor,
        current_version,
        swaps: swap_tx,
        candidates: candidate_tx,
    };
    let mut tasks = link::spawn(&config, &hooks.view, &metrics, links);
    let released = metrics.memory_released.clone();
    let trimmer = tokio::spawn(allocator::trim_periodically(move |bytes| {
        released.inc_by(bytes);
    }));

    // Until asked to stop, or the source ends (the hot thread closes the chunk channel, the
    // uplink drains it and returns).
    let drained = tokio::select! {
        _ = shutdown.wait_for(|s| *s) => None,
        r = &mut tasks.uplink => Some(r),
    };
    stop.store(true, Ordering::SeqCst);
    let hot_result = tokio::task::spawn_blocking(move || hot.join()).await;
    if drained.is_none() {
        // The hot thread has flushed its last chunk; give the uplink a moment to send it.
        if tokio::time::timeout(Duration::from_secs(2), &mut tasks.uplink)
            .await
            .is_err()
        {
            tasks.uplink.abort();
        }
    }
    trimmer.abort();
    for task in tasks.others.into_iter().chain(opened.feed) {
        task.abort();
    }
    link::session::close_session(&tasks.session).await;
    match hot_result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(_)) => Err(anyhow!("the scoring thread panicked")),
        Err(e) => Err(anyhow!("joining the scoring thread: {e}")),
    }
}

/// The spill directory unacknowledged chunks wait in (none: they are held in memory only).
fn open_spill(config: &AgentConfig) -> Option<Spill> {
    let spill_dir = config.model_dir.join(SPILL_DIR);
    Spill::open(&spill_dir)
        .map_err(|e| tracing::error!(dir = %spill_dir.display(), error = %e, "no spill directory: unacknowledged chunks are held in memory only"))
        .ok()
}

/// What a model must match to run on this agent. A ROS 2 robot's joints: configured, or
/// learnt from its first message by the hot thread.
fn compatibility(config: &AgentConfig) -> Compatibility {
    let joints: Arc<OnceLock<Vec<String>>> = Arc::default();
    if let Some(configured) = config.configured_joints() {
        joints.set(configured.to_vec()).ok();
    }
    Compatibility {
        fleet: config.fleet.clone(),
        robot: config.robot.clone(),
        window: config.window(),
        rate: config.rate_hz,
        channels: config.layout().names(),
        joints,
    }
}

/// Serves `/metrics` where the config says (none: no endpoint), and tells the view its URL.
async fn serve_metrics(
    config: &AgentConfig,
    registry: SharedRegistry,
    view: &LiveView,
) -> anyhow::Result<Option<MetricsServer>> {
    let Some(addr) = config.metrics_addr else {
        return Ok(None);
    };
    let server = MetricsServer::start(addr, registry)
        .await
        .with_context(|| format!("binding the metrics endpoint {addr}"))?;
    *view.metrics_url.lock().unwrap_or_else(|p| p.into_inner()) = Some(server.url());
    Ok(Some(server))
}

/// Hands the stored model, if it still verifies, to the hot thread; returns the version floor:
/// no bundle older than one this agent already ran, stored or sent, is taken again.
fn resume_stored_model(
    store: &ModelStore,
    trusted: &TrustedKeys,
    compat: &Compatibility,
    current_version: &AtomicU64,
    swap_tx: &std_mpsc::Sender<LoadedModel>,
) -> anyhow::Result<u64> {
    let version_floor = store.floor().unwrap_or_else(|e| {
        tracing::error!(error = %e, "version floor unreadable: only the stored model's version holds");
        0
    });
    if let Some(bytes) = store.load()? {
        match update::load(&bytes, trusted, compat, Some(version_floor)) {
            Ok(model) => {
                tracing::info!(version = model.version, "resuming with the stored model");
                current_version.store(model.version, Ordering::SeqCst);
                swap_tx.send(model).ok();
            }
            Err(r) => {
                tracing::warn!(error = %r, "stored model refused; learning until a new one arrives")
            }
        }
    }
    Ok(version_floor)
}
