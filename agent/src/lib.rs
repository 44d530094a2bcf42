//! The per-robot agent: data sources, windowing, scoring with the allocation-free f32 scorer
//! (`sentinel-scorer`), alarm hysteresis, Prometheus metrics, an offline buffer and signed
//! model hot-swap.
//!
//! It depends on `sentinel-protocol`, zenoh and tokio, and never on burn: the test command
//! checks that with `cargo tree`.

pub mod alarm;
pub mod config;
pub mod frames;
pub mod metrics;
pub mod model_store;
pub mod runtime;
pub mod source;
pub mod update;

pub use config::{AgentConfig, AlarmPolicy, SourceConfig};
pub use runtime::{run, AgentHooks, LiveView};
