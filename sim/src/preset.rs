//! Named spreads of the fleet a data set is drawn from. `home` is the spread every default was
//! designed on (its sets are byte for byte what they were before presets existed); the others
//! randomize what a different plant would change, so a choice made on one can be tested on
//! another: a seed and a preset name reproduce a set.

use rand::Rng;
use sentinel_protocol::RobotId;

use crate::arm::DOF;
use crate::drive::Friction;
use crate::fixture::Fixture;
use crate::robot::RobotProfile;
use crate::trajectory::Program;

sentinel_protocol::vocabulary! {
    /// Which spread a simulated fleet's robots are drawn from.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub enum Preset("simulator preset", serde) {
        /// The home simulator.
        #[default]
        Home => "home" (help = "the spread the defaults were designed on"),
        /// Other builds and cells.
        Builds => "builds" (help = "randomized builds: link masses and centres, friction laws, sensor lag and ripple, payloads, tempo, pick and place positions"),
        /// Other sensing.
        Sensing => "sensing" (help = "randomized sensing: coloured noise, quantization, slow offset wander, a resonant mount"),
        /// Both.
        Wide => "wide" (help = "builds and sensing randomized together"),
    }
}

impl Preset {
    /// Whether robots' builds (arm, drives, program) are randomized.
    pub fn randomizes_builds(self) -> bool {
        matches!(self, Preset::Builds | Preset::Wide)
    }

    /// Whether robots' sensing (noise colour, resolution, offsets, mount) is randomized.
    pub fn randomizes_sensing(self) -> bool {
        matches!(self, Preset::Sensing | Preset::Wide)
    }
}

impl RobotProfile {
    /// A robot of a fleet drawn from `preset`: the home spread first (so `home` is
    /// [`RobotProfile::sample`] exactly), then what the preset randomizes, from the same `rng`.
    pub fn draw<R: Rng>(id: RobotId, preset: Preset, rng: &mut R) -> RobotProfile {
        let mut p = RobotProfile::sample(id, rng);
        if preset.randomizes_builds() {
            randomize_build(&mut p, rng);
        }
        if preset.randomizes_sensing() {
            randomize_sensing(&mut p, rng);
        }
        p
    }
}

/// Another build of the same arm class: the controller keeps the datasheet model, so its
/// feed-forward misses what the build changed, as an identified model does on a real arm.
fn randomize_build<R: Rng>(p: &mut RobotProfile, rng: &mut R) {
    for link in &mut p.arm.links {
        link.mass *= rng.gen_range(0.92..1.08);
        link.inertia *= rng.gen_range(0.9..1.1);
        for axis in 0..3 {
            link.com[axis] += rng.gen_range(-0.01..0.01);
        }
    }
    let law = |f: &mut Friction, rng: &mut R| {
        f.coulomb *= rng.gen_range(0.6..1.5);
        f.stribeck = f.coulomb * rng.gen_range(1.0..1.8);
        f.stribeck_speed = rng.gen_range(0.01..0.05);
        f.viscous *= rng.gen_range(0.6..1.5);
    };
    for drive in &mut p.drives {
        law(&mut drive.bearing, rng);
        law(&mut drive.gear, rng);
        drive.rotor_inertia *= rng.gen_range(0.8..1.2);
    }
    for pair in &mut p.sensors {
        pair.b.lag_s = rng.gen_range(0.004..0.016);
        pair.b.ripple = rng.gen_range(0.01..0.06);
        for s in [&mut pair.a, &mut pair.b] {
            s.gain = rng.gen_range(0.98..1.02);
            s.bias = rng.gen_range(-0.8..0.8);
        }
    }
    p.can_mass = rng.gen_range(0.2..0.6);
    p.tempo = rng.gen_range(0.85..1.2);
    p.jitter_rad = rng.gen_range(0.03..0.09);
    p.wear_per_hour = rng.gen_range(0.002..0.03);
    let home = Program::HOME;
    let shift = |pose: [f64; DOF], base: (f64, f64), rng: &mut R| -> [f64; DOF] {
        std::array::from_fn(|i| match i {
            0 => rng.gen_range(base.0..base.1),
            1..=3 => pose[i] + rng.gen_range(-0.1..0.1),
            _ => pose[i],
        })
    };
    p.program = Program {
        above_pick: shift(home.above_pick, (0.35, 0.8), rng),
        above_place: shift(home.above_place, (-0.8, -0.35), rng),
        descent: home.descent.map(|d| d * rng.gen_range(0.7..1.3)),
    };
}

/// Other sensing: noise whose spectrum is not flat, a bus that rounds, offsets that wander over
/// many cycles instead of jumping between them, and a mount that rings.
fn randomize_sensing<R: Rng>(p: &mut RobotProfile, rng: &mut R) {
    let colour = rng.gen_range(0.3..0.9);
    let quantum = [0.0, 0.01, 0.02, 0.05][rng.gen_range(0..4)];
    for pair in &mut p.sensors {
        for s in [&mut pair.a, &mut pair.b] {
            s.noise = rng.gen_range(0.02..0.12);
            s.colour = colour;
            s.quantum = quantum;
        }
    }
    p.offset_drift_nm = rng.gen_range(0.05..0.35);
    p.offset_memory = rng.gen_range(0.5..0.95);
    p.fixture = Some(Fixture {
        frequency_hz: rng.gen_range(8.0..25.0),
        damping_ratio: rng.gen_range(0.03..0.15),
        compliance: rng.gen_range(0.5e-6..3e-6),
        floor_vibration: rng.gen_range(0.0..0.3),
    });
}
