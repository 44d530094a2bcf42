//! Sentinel's Zenoh runtime: everything that opens, configures or guards a Zenoh session.
//!
//! - [`config`]: router, peer and client configs with multicast and gossip scouting off and
//!   messages bounded ([`config::harden`]), mutual TLS from `[zenoh.tls]` ([`TlsFiles`]), plain
//!   TCP refused unless allowed, and the options every binary shares ([`ZenohArgs`] from TOML,
//!   [`ZenohFlags`] from the command line).
//! - [`session`]: helpers on open sessions (the endpoint a router bound, waiting for a
//!   subscriber).
//! - [`acl`]: the router's access control by certificate common name, generated from the
//!   fleet's robot list.
//!
//! The wire contract itself (keys, messages, codec, bundle) is `sentinel-protocol`, which links
//! no Zenoh: only the agent, the trainer, the CLI and the system tests depend on this crate.
//!
//! # Feature flags
//! - `test-util`: the loopback router and the bounded await ([`test_util`]), for other crates'
//!   tests.

pub mod acl;
pub mod config;
pub mod session;
#[cfg(feature = "test-util")]
pub mod test_util;

pub use config::{ConfigError, Mode, TlsFiles, ZenohArgs, ZenohFlags};
