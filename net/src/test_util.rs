//! Helpers for network tests across the workspace (feature `test-util`): the one loopback Zenoh
//! setup every test uses.
//!
//! The loopback router listens on `tcp/127.0.0.1:0`, reads back the port the OS gave it, and
//! hands out client configs pointing at it; every config is built by [`crate::config`], so
//! scouting is off. Every await goes through [`within`], so a broken network fails a test in
//! seconds instead of hanging CI.

use std::future::IntoFuture;
use std::time::Duration;

use zenoh::{Config, Session};

use crate::config::{client_config, router_config, LOOPBACK_ANY_PORT};
use crate::session::bound_loopback_endpoint;
/// Upper bound for any single network step in a test.
pub const STEP_TIMEOUT: Duration = Duration::from_secs(10);

/// Awaits `fut` (a future or a zenoh builder), panicking with `what` if it takes longer than
/// [`STEP_TIMEOUT`].
pub async fn within<F: IntoFuture>(what: &str, fut: F) -> F::Output {
    match tokio::time::timeout(STEP_TIMEOUT, fut.into_future()).await {
        Ok(out) => out,
        Err(_) => panic!("timed out after {STEP_TIMEOUT:?} waiting for {what}"),
    }
}

/// An in-process Zenoh router on a loopback port picked by the OS.
pub struct LoopbackRouter {
    /// The router's own session.
    pub session: Session,
    /// Its bound endpoint, e.g. `tcp/127.0.0.1:41234`.
    pub endpoint: String,
}

impl LoopbackRouter {
    /// Starts the router and reads its bound endpoint back.
    pub async fn start() -> Self {
        let config =
            router_config(&[LOOPBACK_ANY_PORT.to_owned()]).expect("loopback router config");
        let session = within("router open", zenoh::open(config))
            .await
            .expect("router session opens");
        let endpoint = within("router locators", bound_loopback_endpoint(&session))
            .await
            .expect("router reports its bound loopback locator");
        Self { session, endpoint }
    }

    /// A client config connected to this router.
    pub fn client_config(&self) -> Config {
        client_config(std::slice::from_ref(&self.endpoint)).expect("loopback client config")
    }

    /// Opens a client session on this router.
    pub async fn client(&self) -> Session {
        within("client open", zenoh::open(self.client_config()))
            .await
            .expect("client session opens")
    }

    /// Closes the router (after its clients, so they do not reconnect-loop).
    pub async fn close(self) {
        within("router close", self.session.close())
            .await
            .expect("router closes");
    }
}
