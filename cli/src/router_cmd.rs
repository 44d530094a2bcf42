//! `sentinel router`: a Zenoh router for tests and small setups (zenohd serves deployments).

use anyhow::anyhow;
use sentinel_protocol::session::bound_loopback_endpoint;
use sentinel_protocol::zenoh_config::router_config;

/// Options of `sentinel router`.
#[derive(clap::Args, Debug)]
pub struct RouterArgs {
    /// Endpoint to listen on (repeat for several); port 0 lets the OS pick.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    listen: Vec<String>,
}

pub fn run(args: RouterArgs) -> anyhow::Result<()> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?
        .block_on(async {
            let session = zenoh::open(router_config(&args.listen)?)
                .await
                .map_err(|e| anyhow!("starting the router: {e}"))?;
            let endpoint = bound_loopback_endpoint(&session).await;
            // One line on stdout for scripts: where to connect.
            println!("{}", endpoint.unwrap_or_else(|| args.listen.join(",")));
            tokio::signal::ctrl_c().await?;
            session.close().await.map_err(|e| anyhow!("closing: {e}"))
        })
}
