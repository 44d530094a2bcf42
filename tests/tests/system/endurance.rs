//! The soak's short mode in the test command (the long run is `scripts/soak.sh`): router,
//! trainer and three agents as processes over mutual TLS for five minutes at 10x, every fault
//! of the schedule once, judged as the long run is (what a five-minute run can judge: RSS
//! slopes need half an hour and are reported only).

use sentinel_tests::log_tails;
use sentinel_tests::soak::{self, SoakOptions};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_short_soak_with_every_fault_loses_nothing_and_stays_bounded() {
    let tmp = tempfile::tempdir().unwrap();
    let opts = SoakOptions::short(tmp.path());
    let report = soak::run(&opts).await;
    let failed = report.failures();
    assert!(
        failed.is_empty(),
        "{failed:#?}\nfaults: {:#?}\n{}",
        report.faults,
        log_tails(tmp.path())
    );
    let injected: Vec<&str> = report.faults.iter().map(|f| f.fault).collect();
    assert_eq!(
        injected.len(),
        soak::schedule::ROUND,
        "one round of every fault: {injected:?}"
    );
    for judged in [
        "no chunk lost",
        "no chunk stored twice",
        "every robot runs its current version",
    ] {
        assert!(
            report
                .checks
                .iter()
                .any(|c| c.name == judged && c.ok == Some(true)),
            "{judged} was judged and held"
        );
    }
    assert!(
        report
            .samples
            .iter()
            .any(|s| s.process == "trainer" && s.life >= 2),
        "the trainer was killed twice and sampled after"
    );
}
