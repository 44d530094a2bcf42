//! The `/metrics` endpoint: a prometheus-client registry served as OpenMetrics text over HTTP;
//! metrics declared once ([`metric_set!`](crate::metric_set)); the tracing set-up and stop-signal handling of
//! every binary; durable file writes ([`durable::write_atomic`]); per-thread nice levels
//! ([`priority`]); glibc's arenas bounded and free pages trimmed back ([`allocator`]).

pub mod allocator;
pub mod durable;
pub mod log_budget;
pub mod metrics;
pub mod priority;

/// The Prometheus client the metric sets are built on, for [`metric_set!`](crate::metric_set)'s expansion.
pub use prometheus_client;

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::http::header::CONTENT_TYPE;
use axum::response::IntoResponse;
use axum::routing::get;
use axum::Router;
use prometheus_client::encoding::text::encode;
use prometheus_client::registry::Registry;

/// The content type Prometheus negotiates for OpenMetrics text.
pub const OPENMETRICS: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// A registry shared between the code that registers metrics and the endpoint.
pub type SharedRegistry = Arc<Mutex<Registry>>;

/// Encodes a registry as OpenMetrics text.
pub fn render(registry: &Registry) -> String {
    let mut text = String::new();
    // Writing into a String cannot fail; an encoder error would be a bug in a metric type.
    if let Err(e) = encode(&mut text, registry) {
        tracing::error!(error = %e, "encoding metrics");
    }
    text
}

/// A bound, running `/metrics` endpoint.
#[derive(Debug)]
pub struct MetricsServer {
    /// The address it listens on (the real port when 0 was asked for).
    pub addr: SocketAddr,
    task: tokio::task::JoinHandle<()>,
}

impl MetricsServer {
    /// Binds `addr` and serves `/metrics` (and `/` with a pointer to it) on the current tokio
    /// runtime until dropped.
    pub async fn start(addr: SocketAddr, registry: SharedRegistry) -> std::io::Result<Self> {
        Self::start_with(addr, registry, Router::new()).await
    }

    /// [`MetricsServer::start`] with the routes of `extra` served beside `/metrics` (the
    /// trainer's read-only `/clips`).
    pub async fn start_with(
        addr: SocketAddr,
        registry: SharedRegistry,
        extra: Router,
    ) -> std::io::Result<Self> {
        let listener = tokio::net::TcpListener::bind(addr).await?;
        let addr = listener.local_addr()?;
        let app = extra
            .route(
                "/metrics",
                get(move || {
                    let registry = registry.clone();
                    async move {
                        let text = {
                            let guard = registry.lock().unwrap_or_else(|p| p.into_inner());
                            render(&guard)
                        };
                        ([(CONTENT_TYPE, OPENMETRICS)], text).into_response()
                    }
                }),
            )
            .route("/", get(|| async { "see /metrics\n" }));
        let task = tokio::spawn(async move {
            if let Err(e) = axum::serve(listener, app).await {
                tracing::error!(error = %e, "metrics endpoint stopped");
            }
        });
        tracing::info!(url = %format!("http://{addr}/metrics"), "serving metrics");
        Ok(MetricsServer { addr, task })
    }

    /// The endpoint's URL.
    pub fn url(&self) -> String {
        format!("http://{}/metrics", self.addr)
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

/// Fetches `url` with a plain HTTP/1.1 GET on loopback (for tests and the demo's checks),
/// bounded by `timeout`. Returns the body as text.
pub async fn fetch(
    addr: SocketAddr,
    path: &str,
    timeout: std::time::Duration,
) -> std::io::Result<String> {
    let (_, body) = fetch_bytes(addr, path, timeout).await?;
    Ok(String::from_utf8_lossy(&body).into_owned())
}

/// [`fetch`], returning the status code and the body's bytes (a clip, say).
pub async fn fetch_bytes(
    addr: SocketAddr,
    path: &str,
    timeout: std::time::Duration,
) -> std::io::Result<(u16, Vec<u8>)> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let work = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        let request = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await?;
        let mut response = Vec::new();
        stream.read_to_end(&mut response).await?;
        let split = response.windows(4).position(|w| w == b"\r\n\r\n");
        let status = std::str::from_utf8(&response[..split.unwrap_or(0)])
            .ok()
            .and_then(|head| head.split_whitespace().nth(1)?.parse().ok())
            .unwrap_or(0);
        let body = split.map_or_else(Vec::new, |at| response[at + 4..].to_vec());
        Ok::<_, std::io::Error>((status, body))
    };
    tokio::time::timeout(timeout, work)
        .await
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "http fetch timed out"))?
}

/// Logs to stderr through `tracing`, filtered by `RUST_LOG` or else `default_filter`
/// (e.g. `"sentinel_agent=info,zenoh=warn"`). Every binary calls it once at start.
pub fn init_tracing(default_filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

/// Sets `stop` to true on Ctrl-C or SIGTERM (what systemd sends), so a service ends cleanly:
/// stores finished, sessions closed.
pub fn stop_on_signal(stop: tokio::sync::watch::Sender<bool>) {
    tokio::spawn(async move {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            match signal(SignalKind::terminate()) {
                Ok(mut term) => {
                    tokio::select! {
                        _ = tokio::signal::ctrl_c() => {}
                        _ = term.recv() => {}
                    }
                }
                Err(_) => {
                    tokio::signal::ctrl_c().await.ok();
                }
            }
        }
        #[cfg(not(unix))]
        tokio::signal::ctrl_c().await.ok();
        tracing::info!("stop signal received");
        stop.send(true).ok();
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use prometheus_client::metrics::counter::Counter;

    #[tokio::test]
    async fn serves_the_registry_as_openmetrics() {
        let mut registry = Registry::default();
        let counter: Counter = Counter::default();
        registry.register("demo_things", "Things", counter.clone());
        counter.inc_by(3);
        let shared = Arc::new(Mutex::new(registry));
        let server = MetricsServer::start("127.0.0.1:0".parse().unwrap(), shared)
            .await
            .unwrap();
        let body = fetch(server.addr, "/metrics", std::time::Duration::from_secs(5))
            .await
            .unwrap();
        assert!(body.contains("demo_things_total 3"), "{body}");
        assert!(body.contains("# EOF"), "{body}");
    }
}
