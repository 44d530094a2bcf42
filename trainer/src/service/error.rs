//! What stops the trainer, or one of its jobs: typed, so a caller (the binary, the demo, a
//! test) can tell a bad config from a lost network or a failed training.

use std::net::SocketAddr;
use std::time::Duration;

use sentinel_model::export::ImportError;
use sentinel_protocol::bundle::BundleError;
use sentinel_protocol::KeyError;

use crate::invalid_setting::InvalidSetting;
use crate::jobs::JobError;
use crate::keyfile::KeyFileError;
use crate::registry::RegistryError;
use crate::rollout::RolloutFileError;
use crate::store::StoreError;

/// Why the trainer, or one of its jobs, failed.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A setting is out of range.
    #[error(transparent)]
    Config(#[from] InvalidSetting),
    /// The Zenoh settings do not make a config.
    #[error(transparent)]
    Zenoh(#[from] sentinel_net::config::ConfigError),
    /// `previous_keys` does not hold public keys.
    #[error("previous_keys: {0}")]
    PreviousKeys(#[source] KeyError),
    /// The signing key file.
    #[error(transparent)]
    Key(#[from] KeyFileError),
    /// The metrics endpoint cannot be bound.
    #[error("binding the metrics endpoint {addr}: {source}")]
    Metrics {
        /// Where it was to listen.
        addr: SocketAddr,
        /// Why it cannot.
        source: std::io::Error,
    },
    /// The Zenoh session did not open in time.
    #[error("opening the zenoh session took over {0:?}")]
    SessionTimeout(Duration),
    /// Zenoh refused an operation (opening, declaring, publishing).
    #[error("{what}: {detail}")]
    Network {
        /// What was being done (`publishing on <key>`).
        what: String,
        /// Zenoh's error.
        detail: String,
    },
    /// The registry.
    #[error(transparent)]
    Registry(#[from] RegistryError),
    /// A robot's store.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The clip directory could not be opened.
    #[error(transparent)]
    Clips(#[from] crate::clips::ClipStoreError),
    /// The rollout file.
    #[error(transparent)]
    Rollout(#[from] RolloutFileError),
    /// A training or a re-signing.
    #[error(transparent)]
    Job(#[from] JobError),
    /// A stored bundle of ours does not verify.
    #[error("a stored bundle: {0}")]
    Bundle(#[from] BundleError),
    /// A stored bundle does not load as a model.
    #[error("a stored model: {0}")]
    Import(#[from] ImportError),
    /// The task running a training died (a panic).
    #[error("the training task failed: {0}")]
    TrainingTask(String),
    /// A version came out of training after its reason was gone: a rollout step undone, or a
    /// rollback that published a higher version meanwhile. Kept in the registry, not published.
    #[error("version {version} was {why}; kept, not published")]
    Overtaken {
        /// The version trained.
        version: u64,
        /// What overtook it.
        why: &'static str,
    },
    /// One of the trainer's tasks ended; the trainer cannot go on half-working.
    #[error("a trainer task {0}")]
    TaskEnded(String),
}

impl ServiceError {
    /// A Zenoh failure while `what`.
    pub(crate) fn network(what: impl Into<String>, e: impl std::fmt::Display) -> ServiceError {
        ServiceError::Network {
            what: what.into(),
            detail: e.to_string(),
        }
    }
}
