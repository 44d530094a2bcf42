//! The per-channel statistics of a residual window (`x - x̂`, `T x n` step-major) the scoring
//! rules take the worst of: L1 error, ripple, band, bias and shape. No allocation.

/// Steps of the centered moving average that [`channel_ripple`] subtracts: what varies faster
/// than about 9 steps (0.09 s at 100 Hz) counts as ripple.
pub const RIPPLE_SPAN: usize = 9;

/// Channel `c`'s L1 error in a residual window (`x - x̂`, `T x n` step-major).
#[inline]
pub fn channel_l1(residual: &[f32], n: usize, c: usize) -> f32 {
    residual.iter().skip(c).step_by(n).map(|r| r.abs()).sum()
}

/// Steps of the slow centered moving average that [`channel_band`] subtracts from the
/// [`RIPPLE_SPAN`]-step one: the band in between (about 2-11 Hz at 100 Hz) is where a wobbling
/// platform or a loose mount oscillates.
pub const BAND_SPAN: usize = 51;

/// Channel `c`'s band energy: the mean square of the residual's [`RIPPLE_SPAN`]-step centered
/// moving average minus its [`BAND_SPAN`]-step one, over the steps where both are complete
/// (0 for windows shorter than [`BAND_SPAN`]): the oscillations too slow for
/// [`channel_ripple`] and too fast to be an offset. No allocation: two running sums.
#[inline]
pub fn channel_band(residual: &[f32], n: usize, c: usize) -> f32 {
    let steps = residual.len() / n;
    if steps < BAND_SPAN {
        return 0.0;
    }
    let at = |t: usize| residual[t * n + c];
    let (half_fast, half_slow) = (RIPPLE_SPAN / 2, BAND_SPAN / 2);
    let first = half_slow;
    let mut fast: f32 = (first - half_fast..=first + half_fast).map(at).sum();
    let mut slow: f32 = (0..BAND_SPAN).map(at).sum();
    let mut energy = 0.0;
    for t in first..steps - half_slow {
        if t > first {
            fast += at(t + half_fast) - at(t - half_fast - 1);
            slow += at(t + half_slow) - at(t - half_slow - 1);
        }
        let band = fast / RIPPLE_SPAN as f32 - slow / BAND_SPAN as f32;
        energy += band * band;
    }
    energy / (steps - 2 * half_slow) as f32
}

/// Channel `c`'s bias: the absolute mean of its residual over the window.
#[inline]
pub fn channel_bias(residual: &[f32], n: usize, c: usize) -> f32 {
    let steps = (residual.len() / n).max(1);
    (residual.iter().skip(c).step_by(n).sum::<f32>() / steps as f32).abs()
}

/// Channel `c`'s shape error: the L1 norm of its residual less the residual's own window mean.
/// A sensor offset that wanders from cycle to cycle (thermal drift) shifts the whole residual
/// and leaves this unchanged; a fault whose torque follows the motion (friction against the
/// velocity, a load that moves with the pose, a taut cable) changes it. No allocation.
#[inline]
pub fn channel_shape(residual: &[f32], n: usize, c: usize) -> f32 {
    let steps = (residual.len() / n).max(1);
    let mean = residual.iter().skip(c).step_by(n).sum::<f32>() / steps as f32;
    residual
        .iter()
        .skip(c)
        .step_by(n)
        .map(|r| (r - mean).abs())
        .sum()
}

/// Channel `c`'s ripple energy: the mean square of the residual minus its centered
/// [`RIPPLE_SPAN`]-step moving average, over the steps where the average is complete. It
/// measures what the reconstruction misses at high frequency (contact impacts, commutation
/// ripple, vibration) and ignores slow offsets, which [`channel_l1`] sees. No allocation: one
/// running sum.
#[inline]
pub fn channel_ripple(residual: &[f32], n: usize, c: usize) -> f32 {
    let steps = residual.len() / n;
    if steps < RIPPLE_SPAN {
        return 0.0;
    }
    let at = |t: usize| residual[t * n + c];
    let half = RIPPLE_SPAN / 2;
    let mut sum: f32 = (0..RIPPLE_SPAN).map(at).sum();
    let mut energy = 0.0;
    for t in half..steps - half {
        if t > half {
            sum += at(t + half) - at(t - half - 1);
        }
        let high = at(t) - sum / RIPPLE_SPAN as f32;
        energy += high * high;
    }
    energy / (steps - 2 * half) as f32
}
