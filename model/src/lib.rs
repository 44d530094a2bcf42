//! Sparse MAF-AAE in burn: the model of `shared/model-spec.md`, its training loop, calibration,
//! evaluation and export to the protocol's model bundle.
//!
//! Filled by the model issue. Until then the crate only holds its place in the layering:
//! it depends on `sentinel-protocol` (the bundle's tensor names and shapes come from
//! [`sentinel_protocol::expected_tensors`]) and nothing above it.
