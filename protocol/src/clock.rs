//! The one wall clock every timestamp of the contract is read from: nanoseconds since the Unix
//! epoch, as messages, manifests and registries carry them.

use std::time::{SystemTime, UNIX_EPOCH};

/// Wall clock, ns since the Unix epoch (0 on a clock set before 1970).
pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_clock_is_after_2025_and_moves_forward() {
        let first = super::unix_now_ns();
        assert!(first > 1_735_689_600_000_000_000, "{first}");
        assert!(super::unix_now_ns() >= first);
    }
}
