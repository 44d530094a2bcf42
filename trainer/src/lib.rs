//! The central retraining service: per-robot data store (MCAP), retrain triggers and queue,
//! training with `sentinel-model`, signing, publishing, the version registry, acks and rollback.
//!
//! The behaviour lives in parts tests drive without a network: [`admission`] (whom it
//! believes), [`scheduler`] (the trigger
//! policy and the queue), [`control`] (operators' requests and their replies), [`delivery`] (models sent again until answered), [`peers`] (the wire format each agent speaks), [`store`], [`registry`], [`jobs`] (train, re-sign, measure drift), [`clips`] (an alarm's evidence as MCAP), [`promotion`] (when a
//! candidate in shadow is promoted or rejected), [`rollout`] (cohorts, success and error
//! conditions of a staged rollout);
//! [`service`] is the thin shell of Zenoh subscribers, queryables and tasks around them.

pub mod admission;
pub mod clips;
pub mod config;
pub mod control;
pub mod delivery;
pub mod invalid_setting;
pub mod jobs;
pub mod keyfile;
pub mod metrics;
pub mod peers;
pub mod promotion;
pub mod registry;
pub mod rollout;
pub mod scheduler;
pub mod service;
pub mod store;
pub mod trigger;

pub use config::{Backend, Enrollment, TrainerConfig, TrainingSettings, Triggers};
pub use service::{run, ServiceError};
