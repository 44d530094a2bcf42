//! The model crate's tests, in one test binary: each module instantiates burn's generic
//! backends anew, and one binary pays that build once instead of four times.
#![allow(clippy::unwrap_used)] // tests fail loudly by design

mod data_parallel;
mod detection;
mod fused;
mod modules;
