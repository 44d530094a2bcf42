//! After load, scoring a window allocates nothing: a counting global allocator proves it.

#![allow(clippy::unwrap_used)]
// tests fail loudly by design
// The one unsafe block of the workspace: a GlobalAlloc must be an `unsafe impl`.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use sentinel_protocol::test_util;
use sentinel_protocol::{RobotId, TrainerKey, TrustedKeys, UnsignedBundle};
use sentinel_scorer::Scorer;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every method forwards to `System` with the caller's arguments unchanged, so `System`'s
// guarantees hold; the counter is a relaxed atomic and touches no memory the allocator manages.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged; the caller upholds `alloc`'s contract.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` through `alloc` above, with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as for dealloc; `new_size` is the caller's, forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn scoring_allocates_nothing_after_load() {
    let mut rng = StdRng::seed_from_u64(1);
    // Conditioned on kinematics: the decoder's input is assembled per window, in place.
    let mut m = test_util::with_inputs(
        test_util::manifest(RobotId::new("arm-01").unwrap(), 1, 150),
        &sentinel_protocol::InputSet::TorquesKinematics.channels(),
    );
    // The costliest scoring options: every channel scored on four statistics of its own,
    // smoothed over 4 windows.
    let stats = |mu: f32, sigma: f32| sentinel_protocol::ChannelStats {
        mu: vec![mu; 12],
        sigma: vec![sigma; 12],
    };
    m.calibration.error_score = sentinel_protocol::ErrorScore::WorstChannelRippleBandOrShape {
        l1: stats(10.0, 2.0),
        ripple: stats(0.1, 0.05),
        band: stats(0.01, 0.005),
        shape: stats(8.0, 2.0),
    };
    m.calibration.smoothing_windows = 4;
    let w = test_util::random_weights(&m, &mut rng);
    let key = TrainerKey::from_seed([4; 32]);
    let verified = UnsignedBundle::new(m, w)
        .unwrap()
        .sign(&key)
        .verify(&TrustedKeys::new([key.public_key()]), &Default::default())
        .unwrap();
    let mut scorer = Scorer::from_bundle(&verified).unwrap();
    let windows: Vec<Vec<f32>> = (0..20)
        .map(|_| (0..150 * 24).map(|_| rng.gen_range(-30.0..30.0)).collect())
        .collect();
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut checksum = 0.0;
    for w in &windows {
        let s = scorer.score(w).unwrap();
        checksum += s.score + scorer.contributions()[0];
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(checksum.is_finite());
    assert_eq!(
        after - before,
        0,
        "scoring 20 windows allocated {} times",
        after - before
    );
}
