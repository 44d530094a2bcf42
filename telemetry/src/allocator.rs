//! glibc's malloc, kept from growing a process that runs for months (the agent, the trainer
//! and the router all call it first thing in `main`).
//!
//! What a burst allocates (the chunks an outage held, a candidate model, a training's tensors,
//! the sessions of a fleet reconnecting to a restarted router) is freed
//! afterwards, but glibc keeps the freed pages resident unless they sit at the top of a heap:
//! a soak saw each agent's resident set step up at every fault and never come down (4-5 MiB in
//! 25 minutes; `malloc_trim` from a debugger gave all of it back). Two remedies, both here:
//! fewer arenas (glibc gives each thread that allocates under contention its own, up to eight
//! per core, so freed memory is scattered over many), and a periodic trim that hands free pages
//! back to the OS ([`release_free_memory`]). Measured side by side in tests/EXPERIMENTS.md.

/// Arenas a process allows when `MALLOC_ARENA_MAX` does not say otherwise.
pub const DEFAULT_ARENAS: i32 = 2;

/// What [`bound_arenas`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arenas {
    /// The process's environment sets `MALLOC_ARENA_MAX`: left to glibc, which read it.
    FromEnvironment,
    /// Bounded to this many.
    Bounded(i32),
    /// Not glibc, or glibc refused: left as it was.
    Unchanged,
}

/// Bounds glibc's arenas to `arenas` unless the environment already says how many; call it
/// first in `main`, before any thread starts.
pub fn bound_arenas(arenas: i32) -> Arenas {
    if std::env::var_os("MALLOC_ARENA_MAX").is_some() {
        return Arenas::FromEnvironment;
    }
    imp::set_arena_max(arenas)
}

/// How often a process trims: rare enough to cost nothing (one pass over malloc's free lists),
/// often enough that a burst's pages go back within a minute.
pub const TRIM_EVERY: std::time::Duration = std::time::Duration::from_secs(60);

/// Hands the pages malloc holds free back to the OS; returns the bytes the resident set shrank
/// by (0 where there is nothing to trim or no glibc).
pub fn release_free_memory() -> u64 {
    let before = resident_kib();
    imp::trim();
    before.saturating_sub(resident_kib()) * 1024
}

/// Trims every [`TRIM_EVERY`] on a blocking thread, telling `released` how many bytes came
/// back each time (a counter's `inc_by` where the process serves metrics).
pub async fn trim_periodically(released: impl Fn(u64) + Send + 'static) {
    let mut every = tokio::time::interval(TRIM_EVERY);
    every.tick().await;
    loop {
        every.tick().await;
        if let Ok(bytes) = tokio::task::spawn_blocking(release_free_memory).await {
            released(bytes);
            tracing::debug!(bytes, "freed memory handed back to the OS");
        }
    }
}

/// This process's resident set, KiB (0 when /proc cannot say).
fn resident_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|status| {
            status
                .lines()
                .find_map(|line| line.strip_prefix("VmRSS:"))
                .and_then(|rest| rest.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod imp {
    use super::Arenas;

    #[allow(unsafe_code)]
    pub fn trim() {
        // SAFETY: malloc_trim takes an integer and only returns free memory to the OS, under
        // malloc's own locks; no pointer is involved.
        unsafe {
            libc::malloc_trim(0);
        }
    }

    #[allow(unsafe_code)]
    pub fn set_arena_max(arenas: i32) -> Arenas {
        // SAFETY: mallopt takes two integers and only changes malloc's own parameters; it is
        // called before the process starts any thread.
        if unsafe { libc::mallopt(libc::M_ARENA_MAX, arenas) } == 1 {
            Arenas::Bounded(arenas)
        } else {
            Arenas::Unchanged
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    use super::Arenas;

    pub fn set_arena_max(_arenas: i32) -> Arenas {
        Arenas::Unchanged
    }

    pub fn trim() {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glibc_takes_the_bound_unless_the_environment_set_one() {
        let expected = if std::env::var_os("MALLOC_ARENA_MAX").is_some() {
            Arenas::FromEnvironment
        } else if cfg!(all(target_os = "linux", target_env = "gnu")) {
            Arenas::Bounded(DEFAULT_ARENAS)
        } else {
            Arenas::Unchanged
        };
        assert_eq!(bound_arenas(DEFAULT_ARENAS), expected);
    }

    #[test]
    fn freed_pages_go_back_to_the_os() {
        // Many small blocks, every other one kept: the freed ones are scattered below live
        // memory, where glibc keeps them resident until trimmed.
        let mut blocks: Vec<Vec<u8>> = (0..20_000).map(|i| vec![i as u8; 2400]).collect();
        let kept: Vec<Vec<u8>> = blocks.iter().step_by(40).cloned().collect();
        for block in blocks.iter_mut().skip(1).step_by(2) {
            *block = Vec::new();
        }
        blocks.retain(|b| !b.is_empty());
        drop(blocks);
        assert!(resident_kib() > 0, "/proc/self/status has VmRSS");
        if cfg!(all(target_os = "linux", target_env = "gnu")) {
            let released = release_free_memory();
            assert!(
                released > 8 << 20,
                "released {released} bytes of about 48 MiB freed"
            );
        }
        assert_eq!(kept.len(), 500);
    }
}
