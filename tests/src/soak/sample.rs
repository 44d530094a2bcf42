//! Reading a process's resources from `/proc` and a directory's size: what the soak samples.

use std::path::Path;

/// RSS (MiB), open file descriptors and threads of process `pid`; `None` once it is gone.
pub fn process(pid: u32) -> Option<(f64, f64, f64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<f64> {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    let rss_kib = field("VmRSS:")?;
    let threads = field("Threads:")?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as f64;
    Some((rss_kib / 1024.0, fds, threads))
}

/// Series in a `/metrics` text: its sample lines.
pub fn series_count(metrics: &str) -> f64 {
    metrics
        .lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .count() as f64
}

/// Bytes of the regular files under `dir`, recursively (0 if it is missing).
pub fn dir_bytes(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|entry| match entry.file_type() {
            Ok(t) if t.is_dir() => dir_bytes(&entry.path()),
            Ok(t) if t.is_file() => entry.metadata().map_or(0, |m| m.len()),
            _ => 0,
        })
        .sum()
}

/// Model bundle files (`*.bundle`) directly in `dir` (0 if it is missing).
pub fn bundle_files(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".bundle"))
            .count()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_read_from_proc() {
        let (rss, fds, threads) = process(std::process::id()).expect("this process exists");
        assert!(
            rss > 1.0 && fds >= 3.0 && threads >= 1.0,
            "{rss} {fds} {threads}"
        );
        assert_eq!(process(u32::MAX), None);
        assert_eq!(series_count("# HELP a x\na 1\nb{c=\"d\"} 2\n# EOF\n"), 2.0);
    }
}
