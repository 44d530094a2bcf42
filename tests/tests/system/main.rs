//! The system tests that talk to the fleet over Zenoh themselves, in one test binary.
//!
//! Each module is one scenario file. They share a binary because using Zenoh's session API
//! costs a test binary about 40 s of build whatever it does with it (six binaries spent four
//! minutes of every cold build on it); the harness still runs two tests at a time, as it did
//! within each file. The tests that only drive processes (`ros2`, `tls_load`, `observability`,
//! `parity`) stay binaries of their own.
#![allow(clippy::unwrap_used)] // tests fail loudly by design

// First by name, so the 5-minute soak starts at once and runs beside the other scenarios
// instead of alone after them (the harness starts tests in name order, two at a time).
mod endurance;
mod faults;
mod fleet;
mod identity;
mod mtls;
mod rollout;
mod upgrade;
