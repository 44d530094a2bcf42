//! The per-robot agent: data sources, windowing, scoring with the allocation-free f32 scorer
//! (`sentinel-scorer`), alarm hysteresis (`sentinel_protocol::alarm`), Prometheus metrics, an offline buffer and signed
//! model hot-swap.
//!
//! It depends on `sentinel-protocol`, `sentinel-dataset` (replay formats), zenoh and tokio,
//! and never on burn: the test command checks that with `cargo tree`.
//!
//! The behaviour lives in small cores that tests drive without a network:
//! [`scoring::ScoringCore`] (one frame in: chunk, window, swap point, candidate changes, score,
//! alarm; what happened out, counted by one [`scoring::Observer`]),
//! [`offline_buffer::OfflineBuffer`] (what the uplink holds, sends, resends and drops),
//! [`source::Ros2Source`] (a ROS 2 robot's JointState samples in, frames out) and
//! [`shadow::Shadow`] (a candidate scoring next to production);
//! [`runtime`] is the thin shell that starts the scoring thread (`hot_loop`) and the network
//! tasks (`link`: the session opened in the background, uplink, alarms, status, one task for
//! production and candidate models, shadow reports).
//!
//! # Feature flags
//! - `sim` (default): the embedded simulator as a source (`[source] kind = "sim"`). Without
//!   it the agent links no simulator and replays files only.

pub mod config;
pub mod frames;
mod hot_loop;
mod link;
pub mod live;
pub mod metrics;
pub mod model_store;
pub mod offline_buffer;
pub mod placement;
pub mod runtime;
pub mod scoring;
pub mod shadow;
pub mod source;
pub mod spill;
pub mod update;

pub use config::{AgentConfig, AlarmPolicy, SourceConfig};
pub use live::LiveView;
pub use runtime::{run, AgentHooks};
