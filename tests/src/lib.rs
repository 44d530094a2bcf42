//! Workspace-level integration tests. The tests live in `tests/tests/`; this library will hold
//! the helpers they share (spawning `sentinel-*` processes on loopback, waiting on events).
