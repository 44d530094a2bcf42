//! `sentinel router`: the fleet's Zenoh router, in deployments (`--zenoh-config` with
//! zenohd's `router.json5`) and in tests. It is zenoh's router built with the corrected TLS
//! link of `vendor/zenoh-link-tls` (eclipse-zenoh/zenoh#2557); zenohd 1.10.2's own TLS link
//! corrupts memory under load, so a mutual-TLS fleet must not run on zenohd.

use std::path::PathBuf;

use anyhow::{anyhow, Context};
use sentinel_net::config::{Mode, ZenohArgs, ZenohFlags};
use sentinel_net::session::bound_loopback_endpoint;
use sentinel_telemetry::allocator;

/// Options of `sentinel router`.
#[derive(clap::Args, Debug)]
pub struct RouterArgs {
    /// Zenoh endpoints and TLS (default: the --zenoh-config file's listen endpoints, else
    /// tls/127.0.0.1:7447; port 0 lets the OS pick). tls/ needs the --tls-* files (the
    /// router's from `sentinel pki issue --router`) or the file's transport.link.tls; tcp/
    /// needs --allow-plain-tcp. The mode is always router: --zenoh-mode other than router is
    /// refused.
    #[command(flatten)]
    zenoh: ZenohFlags,
    /// Access control by certificate common name: the JSON `sentinel acl` prints.
    #[arg(long, value_name = "FILE")]
    acl: Option<PathBuf>,
}

pub fn run(args: RouterArgs) -> anyhow::Result<()> {
    // Before the runtime starts its threads (glibc reads the bound when it makes an arena).
    let arenas = allocator::bound_arenas(allocator::DEFAULT_ARENAS);
    tracing::debug!(?arenas, "malloc arenas");
    if let Some(mode) = args.zenoh.mode.filter(|m| *m != Mode::Router) {
        anyhow::bail!(
            "--zenoh-mode {mode:?}: `sentinel router` always runs as a Zenoh router (agents and trainers take --zenoh-mode)"
        );
    }
    let mut zenoh = ZenohArgs::default();
    args.zenoh.apply(&mut zenoh);
    if zenoh.listen.is_empty() && zenoh.config_file.is_none() {
        zenoh.listen = vec!["tls/127.0.0.1:7447".into()];
    }
    zenoh.mode = Mode::Router;
    let mut config = zenoh.to_config()?;
    if let Some(path) = &args.acl {
        let acl = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
        config
            .insert_json5("access_control", &acl)
            .map_err(|e| anyhow!("{}: not an access_control section: {e}", path.display()))?;
    }
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(async {
            let session = zenoh::open(config)
                .await
                .map_err(|e| anyhow!("starting the router: {e}"))?;
            let endpoint = bound_loopback_endpoint(&session).await;
            // One line on stdout for scripts: where to connect.
            println!("{}", endpoint.unwrap_or_else(|| zenoh.listen.join(",")));
            // Ctrl-C or SIGTERM (systemd's stop) closes the sessions cleanly.
            let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
            sentinel_telemetry::stop_on_signal(stop_tx);
            // A restarted router sees its whole fleet reconnect at once; what those sessions'
            // handshakes allocated goes back to the OS instead of staying resident.
            let trimmer = tokio::spawn(allocator::trim_periodically(|_| {}));
            stop_rx.wait_for(|stop| *stop).await.ok();
            trimmer.abort();
            session.close().await.map_err(|e| anyhow!("closing: {e}"))
        })
}
