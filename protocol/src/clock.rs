//! The one wall clock every timestamp of the contract is read from: nanoseconds since the Unix
//! epoch, as messages, manifests and registries carry them.

use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

/// A fixed error added to every reading of this process's clock; zero unless
/// [`set_process_offset_ns`] was called.
static PROCESS_OFFSET_NS: AtomicI64 = AtomicI64::new(0);

/// Wall clock, ns since the Unix epoch (0 on a clock set before 1970), plus this process's
/// offset.
pub fn unix_now_ns() -> u64 {
    let host = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
    host.saturating_add_signed(PROCESS_OFFSET_NS.load(Ordering::Relaxed))
}

/// Makes this process read the wall clock `offset_ns` off the host's: a robot whose clock is
/// wrong (no time sync, a reset RTC), as the soak injects into one agent. The host's clock is
/// never touched, so other processes on the machine are not affected.
pub fn set_process_offset_ns(offset_ns: i64) {
    PROCESS_OFFSET_NS.store(offset_ns, Ordering::Relaxed);
}

#[cfg(test)]
mod tests {
    use super::*;

    // One test: the offset is process-wide, and tests run in parallel.
    #[test]
    fn the_clock_moves_forward_and_an_offset_shifts_every_reading() {
        let first = unix_now_ns();
        assert!(first > 1_735_689_600_000_000_000, "{first}");
        assert!(unix_now_ns() >= first);
        let hour = 3_600_000_000_000_u64;
        set_process_offset_ns(-(hour as i64));
        let behind = unix_now_ns();
        set_process_offset_ns(i64::MAX);
        let far = unix_now_ns();
        set_process_offset_ns(0);
        let after = unix_now_ns();
        assert!(
            behind < first && first - behind > hour - 1_000_000_000,
            "{first} {behind}"
        );
        assert!(far > first + (i64::MAX as u64) / 2, "{far}");
        assert!(after >= first);
    }
}
