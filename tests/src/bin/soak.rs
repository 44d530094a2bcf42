//! `soak`: the fleet for hours under a fault schedule (tests/src/soak), outside the test
//! command; scripts/soak.sh builds and runs it. Writes `report.json` (every sample, fault and
//! check), `panels.json` and `soak.png` (resident memory, descriptors, threads, series and
//! storage over time) into `--out`, prints the checks and exits non-zero if one failed.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use sentinel_tests::soak::{self, judge::Bounds, SoakOptions};

/// Runs router, trainer and agents as processes over mutual TLS with a fault schedule
/// (router restarts, trainer kills during training and writes, agent restarts, a silent
/// partition, a full disk, an aborted rollout, an agent's clock set back, a certificate that
/// expires and is re-issued) and judges resource growth and delivery.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// Wall time, minutes.
    #[arg(long, default_value_t = 120.0)]
    minutes: f64,
    /// Robots (at least 2).
    #[arg(long, default_value_t = 10)]
    robots: usize,
    /// Replay speed of every agent (robot time over wall time).
    #[arg(long, default_value_t = 10.0)]
    speed: f64,
    /// Seconds between two samples.
    #[arg(long, default_value_t = 10.0)]
    sample_s: f64,
    /// KEY=VALUE set in the environment of every other agent (arm-02, arm-04, ...), to
    /// compare a setting side by side in one run (e.g. MALLOC_ARENA_MAX=2). Repeatable.
    #[arg(long, value_parser = key_value)]
    even_agents_env: Vec<(String, String)>,
    /// Directory for the processes' data and logs and the report (emptied first).
    #[arg(long, default_value = "target/soak")]
    out: PathBuf,
}

fn key_value(text: &str) -> Result<(String, String), String> {
    match text.split_once('=') {
        Some((key, value)) if !key.is_empty() => Ok((key.to_owned(), value.to_owned())),
        _ => Err(format!("{text:?} is not KEY=VALUE")),
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> ExitCode {
    let args = Args::parse();
    let positive = |v: f64| v.is_finite() && v > 0.0;
    let valid = args.robots >= 2
        && positive(args.minutes)
        && positive(args.sample_s)
        && args.speed.is_finite()
        && args.speed >= 1.0;
    if !valid {
        eprintln!("soak: --robots >= 2, --minutes > 0, --speed >= 1 and --sample-s > 0");
        return ExitCode::from(2);
    }
    std::fs::remove_dir_all(&args.out).ok();
    let opts = SoakOptions {
        dir: args.out.clone(),
        duration: Duration::from_secs_f64(args.minutes * 60.0),
        robots: args.robots,
        speed: args.speed,
        sample_every: Duration::from_secs_f64(args.sample_s),
        bounds: Bounds::SOAK,
        even_agents_env: args.even_agents_env.clone(),
    };
    eprintln!(
        "soak: {} robots at {}x for {} min ({:.0} robot-hours) in {}",
        opts.robots,
        opts.speed,
        args.minutes,
        args.minutes / 60.0 * opts.speed * opts.robots as f64,
        opts.dir.display()
    );
    let report = soak::run(&opts).await;
    let write = |name: &str, value: &serde_json::Value| {
        let path = opts.dir.join(name);
        std::fs::write(
            &path,
            serde_json::to_string_pretty(value).unwrap_or_default(),
        )
        .map(|()| path)
    };
    let Ok(json) = serde_json::to_value(&report) else {
        eprintln!("soak: the report does not serialize");
        return ExitCode::FAILURE;
    };
    match (
        write("report.json", &json),
        write("panels.json", &report.panels()),
    ) {
        (Ok(r), Ok(p)) => {
            let png = opts.dir.join("soak.png");
            let plotted = std::process::Command::new(sentinel_tests::bin("sentinel"))
                .arg("plot")
                .arg(&p)
                .arg("--out")
                .arg(&png)
                .status();
            eprintln!(
                "report: {}; plot: {} ({plotted:?})",
                r.display(),
                png.display()
            );
        }
        (r, p) => eprintln!("soak: writing the report failed: {r:?} {p:?}"),
    }
    for fault in &report.faults {
        println!(
            "fault  {:>7.0} s  {:<22} {:>5.1} s  {}",
            fault.at_s, fault.fault, fault.took_s, fault.note
        );
    }
    for check in &report.checks {
        let verdict = match check.ok {
            Some(true) => "ok  ",
            Some(false) => "FAIL",
            None => "info",
        };
        println!("{verdict}  {}: {}", check.name, check.detail);
    }
    let failed = report.failures().len();
    println!(
        "{} checks, {failed} failed; {:.0} s of wall time, {:.0} robot-hours",
        report.checks.len(),
        report.wall_s,
        report.robot_hours
    );
    if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_environment_setting_is_key_equals_value() {
        assert_eq!(
            key_value("MALLOC_ARENA_MAX=2"),
            Ok(("MALLOC_ARENA_MAX".into(), "2".into()))
        );
        assert_eq!(key_value("A=b=c"), Ok(("A".into(), "b=c".into())));
        assert_eq!(key_value("EMPTY="), Ok(("EMPTY".into(), String::new())));
        for bad in ["MALLOC_ARENA_MAX", "=2", ""] {
            let error = key_value(bad).unwrap_err();
            assert!(error.contains("KEY=VALUE"), "{bad}: {error}");
        }
        let args = Args::try_parse_from(["soak", "--even-agents-env", "X=1"]).unwrap();
        assert_eq!(args.even_agents_env, vec![("X".to_owned(), "1".to_owned())]);
        assert!(Args::try_parse_from(["soak", "--even-agents-env", "X"]).is_err());
    }
}
