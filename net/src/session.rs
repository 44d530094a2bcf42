//! Small runtime helpers around open Zenoh sessions, shared by tests, the demo and the binaries.

use std::time::Duration;

use zenoh::pubsub::Publisher;
use zenoh::Session;

/// Opens a session on `config` (built by [`crate::config`], so never scouting). Not generic:
/// a binary that only opens, queries and closes does not instantiate Zenoh's builders itself.
pub async fn open(config: zenoh::Config) -> zenoh::Result<Session> {
    zenoh::open(config).await
}

/// Closes `session`. Its error is dropped: at shutdown there is nothing left to do about it,
/// and the router notices a vanished session at its lease anyway.
pub async fn close(session: &Session) {
    session.close().await.ok();
}

/// The TCP or TLS endpoint a router or peer actually bound on 127.0.0.1 (the port the OS picked
/// when it listened on port 0), e.g. `tls/127.0.0.1:41234`.
pub async fn bound_loopback_endpoint(session: &Session) -> Option<String> {
    session
        .info()
        .locators()
        .await
        .iter()
        .map(|l| l.to_string())
        .find(|l| {
            (l.starts_with("tcp/127.0.0.1:") || l.starts_with("tls/127.0.0.1:"))
                && !l.ends_with(":0")
        })
}

/// Why waiting for a subscriber ended without one.
#[derive(Debug, thiserror::Error)]
pub enum MatchingError {
    /// No subscriber appeared in time.
    #[error("no subscriber matched {key} within {timeout:?}")]
    Timeout {
        /// The publisher's key.
        key: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// Waits until the router reports at least one subscriber matching `publisher`, so that a first
/// publication is not lost to declaration propagation. Event-driven: no polling, no sleeps.
pub async fn wait_for_subscriber(
    publisher: &Publisher<'_>,
    timeout: Duration,
) -> Result<(), MatchingError> {
    let zenoh_err = |e: zenoh::Error| MatchingError::Zenoh(e.to_string());
    // Listener first, status second: a match between the two is still seen.
    let listener = publisher.matching_listener().await.map_err(zenoh_err)?;
    if publisher
        .matching_status()
        .await
        .map_err(zenoh_err)?
        .matching()
    {
        return Ok(());
    }
    let wait = async {
        while let Ok(status) = listener.recv_async().await {
            if status.matching() {
                return Ok(());
            }
        }
        Err(MatchingError::Zenoh("matching listener closed".into()))
    };
    tokio::time::timeout(timeout, wait)
        .await
        .map_err(|_| MatchingError::Timeout {
            key: publisher.key_expr().to_string(),
            timeout,
        })?
}

/// Why a query got no answer.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// Zenoh refused the query.
    #[error("query {key}: {detail}")]
    Zenoh {
        /// The queried key.
        key: String,
        /// Zenoh's error.
        detail: String,
    },
    /// Nobody answered within the timeout.
    #[error("no answer on {key} within {timeout:?}")]
    NoAnswer {
        /// The queried key.
        key: String,
        /// How long the query waited.
        timeout: Duration,
    },
}

/// Queries `key` with `payload` and collects the payload of every successful answer that
/// arrives within `timeout`: at least one, else [`QueryError::NoAnswer`]. Not generic, so a
/// binary that only asks questions does not instantiate Zenoh's query builders itself.
pub async fn query(
    session: &Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
) -> Result<Vec<Vec<u8>>, QueryError> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .await
        .map_err(|e| QueryError::Zenoh {
            key: key.to_owned(),
            detail: e.to_string(),
        })?;
    let mut answers = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            answers.push(sample.payload().to_bytes().into_owned());
        }
    }
    if answers.is_empty() {
        return Err(QueryError::NoAnswer {
            key: key.to_owned(),
            timeout,
        });
    }
    Ok(answers)
}
