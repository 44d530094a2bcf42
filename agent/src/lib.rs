//! The per-robot agent: data sources, windowing, scoring with the allocation-free f32 scorer
//! (`sentinel-scorer`), alarm hysteresis (`sentinel_protocol::alarm`), Prometheus metrics, an offline buffer and signed
//! model hot-swap.
//!
//! It depends on `sentinel-protocol`, `sentinel-dataset` (replay formats), zenoh and tokio,
//! and never on burn: the test command checks that with `cargo tree`.
//!
//! The behaviour lives in small cores that tests drive without a network:
//! [`scoring::ScoringCore`] (one frame in: chunk, window, swap point, score, alarm) and
//! [`offline_buffer::OfflineBuffer`] (what the uplink holds, sends, resends and drops),
//! [`source::Ros2Source`] (a ROS 2 robot's JointState samples in, frames out),
//! [`shadow::Shadow`] (a candidate scoring next to production) and [`candidate::ShadowBatch`]
//! (what the next shadow report holds);
//! [`runtime`] is the thin thread-and-tasks shell around them, and its network tasks (the
//! session opened in the background, uplink, alarms, status, model updates) live in `link`.
//!
//! # Feature flags
//! - `sim` (default): the embedded simulator as a source (`[source] kind = "sim"`). Without
//!   it the agent links no simulator and replays files only.

pub mod candidate;
pub mod config;
pub mod frames;
mod link;
pub mod live;
pub mod metrics;
pub mod model_store;
pub mod offline_buffer;
pub mod runtime;
pub mod scoring;
pub mod shadow;
pub mod source;
pub mod spill;
pub mod update;
mod uplink;

pub use config::{AgentConfig, AlarmPolicy, SourceConfig};
pub use live::LiveView;
pub use runtime::{run, AgentHooks};
