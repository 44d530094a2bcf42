//! The fleet session: opened in the background and retried for as long as it takes, the
//! robot's liveliness token held on it, closed within a bound at shutdown.

use std::time::Duration;

use tokio::sync::watch;
use zenoh::Session;

use crate::metrics::AgentMetrics;

/// Bound on one attempt to open the session.
const OPEN_TIMEOUT: Duration = Duration::from_secs(10);
/// First and longest wait between two attempts to open the session.
const RETRY_FIRST: Duration = Duration::from_millis(250);
const RETRY_MAX: Duration = Duration::from_secs(5);
/// Bound on closing the session at shutdown.
const CLOSE_TIMEOUT: Duration = Duration::from_secs(10);

/// Opens a session, retrying with backoff for as long as it takes (counting each failure in
/// `failures`); `what` names it in the log (`fleet`, `ros2`).
pub(crate) async fn open_with_retry(
    config: zenoh::Config,
    what: &'static str,
    failures: &prometheus_client::metrics::counter::Counter,
) -> Session {
    let mut wait = RETRY_FIRST;
    loop {
        match tokio::time::timeout(OPEN_TIMEOUT, zenoh::open(config.clone())).await {
            Ok(Ok(session)) => return session,
            Ok(Err(e)) => {
                tracing::warn!(session = what, error = %e, retry_in = ?wait, "opening the zenoh session failed; scoring goes on");
            }
            Err(_) => {
                tracing::warn!(session = what, retry_in = ?wait, "opening the zenoh session timed out; scoring goes on");
            }
        }
        failures.inc();
        tokio::time::sleep(wait).await;
        wait = (wait * 2).min(RETRY_MAX);
    }
}

/// Opens the fleet session, retrying with backoff until it opens, declares the robot's
/// liveliness token and publishes the session on `slot`; then holds the token until aborted.
pub(crate) async fn keep_session(
    config: zenoh::Config,
    alive_key: String,
    slot: watch::Sender<Option<Session>>,
    metrics: AgentMetrics,
) {
    let session = open_with_retry(config, "fleet", &metrics.session_open_failures).await;
    tracing::info!("zenoh session open");
    let _token = match session.liveliness().declare_token(alive_key).await {
        Ok(token) => Some(token),
        Err(e) => {
            tracing::error!(error = %e, "declaring the liveliness token");
            None
        }
    };
    metrics.session_open.set(1);
    slot.send_replace(Some(session));
    std::future::pending::<()>().await;
}

/// Closes the fleet's session, if it was opened, within [`CLOSE_TIMEOUT`].
pub(crate) async fn close_session(session_rx: &watch::Receiver<Option<Session>>) {
    let session = session_rx.borrow().clone();
    if let Some(session) = session {
        if let Err(e) = tokio::time::timeout(CLOSE_TIMEOUT, session.close()).await {
            tracing::warn!(error = %e, "closing the zenoh session timed out");
        }
    }
}
