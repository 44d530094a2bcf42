//! The central retraining service: per-robot window store (MCAP), retrain triggers, training
//! with `sentinel-model`, signing, publishing, registry, acks and rollback.
//!
//! Filled by the fleet issue.
