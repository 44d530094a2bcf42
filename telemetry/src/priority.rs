//! The calling thread's nice level. On Linux nice is per thread, so a process can run its
//! urgent thread (the agent's scoring) favoured and its background work (the trainer's
//! training) yielding, without touching its other threads. Threads inherit the level of the
//! thread that starts them.

/// Sets the calling thread's nice level (-20 most favoured .. 19; lowering it below the
/// current level needs `CAP_SYS_NICE` or an `RLIMIT_NICE` that allows it).
pub fn set_current_thread_nice(nice: i32) -> std::io::Result<()> {
    imp::set(nice)
}

/// The calling thread's nice level.
pub fn current_thread_nice() -> std::io::Result<i32> {
    imp::get()
}

#[cfg(target_os = "linux")]
mod imp {
    // A thread id in the PRIO_PROCESS namespace names one thread on Linux.
    pub fn set(nice: i32) -> std::io::Result<()> {
        rustix::process::setpriority_process(Some(rustix::thread::gettid()), nice)
            .map_err(std::io::Error::from)
    }
    pub fn get() -> std::io::Result<i32> {
        rustix::process::getpriority_process(Some(rustix::thread::gettid()))
            .map_err(std::io::Error::from)
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    fn unsupported() -> std::io::Error {
        std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            "per-thread nice levels are Linux's",
        )
    }
    pub fn set(_nice: i32) -> std::io::Result<()> {
        Err(unsupported())
    }
    pub fn get() -> std::io::Result<i32> {
        Err(unsupported())
    }
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn a_thread_yields_alone_and_its_children_inherit_it() {
        let before = current_thread_nice().unwrap();
        let (own, child) = std::thread::spawn(|| {
            set_current_thread_nice(7).unwrap();
            let child = std::thread::spawn(|| current_thread_nice().unwrap())
                .join()
                .unwrap();
            (current_thread_nice().unwrap(), child)
        })
        .join()
        .unwrap();
        assert_eq!((own, child), (7, 7));
        assert_eq!(
            current_thread_nice().unwrap(),
            before,
            "other threads keep theirs"
        );
    }
}
