//! What the scoring-core tests share: a signed model laid out as the agent loads it.

use rand::rngs::StdRng;
use rand::SeedableRng;
use sentinel_agent::update::{self, Compatibility, LoadedModel};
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
