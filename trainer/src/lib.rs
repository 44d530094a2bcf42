//! The central retraining service: per-robot data store (MCAP), retrain triggers and queue,
//! training with `sentinel-model`, signing, publishing, the version registry, acks and rollback.

pub mod config;
pub mod jobs;
pub mod keyfile;
pub mod metrics;
pub mod registry;
pub mod service;
pub mod store;

pub use config::{Backend, TrainerConfig, TrainingSettings, Triggers};
pub use service::run;
