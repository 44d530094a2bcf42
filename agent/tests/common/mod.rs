//! What the scoring-core tests share: a signed model laid out as the agent loads it.

use std::sync::Arc;

use prometheus_client::registry::Registry;
use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_agent::metrics::AgentMetrics;
use sentinel_agent::scoring::{Observer, ScoringCore};
use sentinel_agent::update::{self, Compatibility, LoadedModel};
use sentinel_agent::{AlarmPolicy, LiveView};
use sentinel_protocol::bundle::{Manifest, UnsignedBundle};
use sentinel_protocol::{test_util, Rate, RobotId, TrainerKey, TrustedKeys};

/// Window length and stride of the test models, frames.
pub const LENGTH: usize = 30;
/// See [`LENGTH`].
pub const STRIDE: usize = 10;

/// The robot of every test model.
pub fn robot() -> RobotId {
    RobotId::new("arm-01").unwrap()
}

/// A random model's manifest of `version` for [`robot`], at [`LENGTH`].
pub fn manifest(version: u64) -> Manifest {
    test_util::manifest(robot(), version, LENGTH as u32)
}

/// `manifest` with random weights (seeded by its version), signed by `key` and loaded as the
/// agent's update path loads a bundle.
pub fn loaded(manifest: Manifest, key: &TrainerKey) -> LoadedModel {
    let weights =
        test_util::random_weights(&manifest, &mut StdRng::seed_from_u64(manifest.version));
    let bytes = UnsignedBundle::new(manifest, weights)
        .unwrap()
        .sign(key)
        .to_bytes();
    let compat = Compatibility {
        fleet: sentinel_protocol::FleetId::new("demo").unwrap(),
        robot: robot(),
        window: (LENGTH, STRIDE),
        rate: Rate::Hz100,
        channels: sentinel_protocol::channels::standard_channel_names(),
        joints: Default::default(),
    };
    update::load(&bytes, &TrustedKeys::new([key.public_key()]), &compat, None).unwrap()
}

/// A scoring core for [`robot`]'s standard torque frames at 100 Hz.
pub fn core() -> ScoringCore {
    ScoringCore::new(
        robot(),
        7,
        100.0,
        sentinel_protocol::ChannelLayout::STANDARD,
        (LENGTH, STRIDE),
        AlarmPolicy::default(),
    )
}

/// An observer counting into `metrics` and a view of its own.
pub fn observer(metrics: AgentMetrics) -> Observer {
    Observer::new(metrics, Arc::new(LiveView::default()))
}

/// Metrics of [`robot`], in a registry of their own.
pub fn metrics() -> AgentMetrics {
    AgentMetrics::register(&mut Registry::default(), &robot())
}
