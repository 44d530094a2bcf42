//! Physics simulator of a fleet of 6-axis arms doing pick-and-place, with the 12 voraus-AD
//! anomaly types, voraus-AD parquet and MCAP readers/writers and a streaming source API.
//!
//! Filled by the simulator issue. It depends on `sentinel-protocol` only (frames are produced
//! in [`sentinel_protocol::CHANNEL_NAMES`] order).
