//! The per-robot agent: data sources, windowing, the allocation-free f32 scorer, alarm
//! hysteresis, Prometheus metrics and signed model hot-swap.
//!
//! Filled by the scorer and fleet issues. It depends on `sentinel-protocol`, zenoh and tokio,
//! and never on burn: the test command checks that with `cargo tree`.
