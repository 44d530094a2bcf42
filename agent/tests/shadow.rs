//! Shadow scoring through the scoring core, as the scoring thread drives it: a candidate scores
//! every window next to production and raises nothing; production's windows, scores and alarms
//! are the same with a candidate loaded, swapped or dropped as without one.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use sentinel_agent::metrics::AgentMetrics;
use sentinel_agent::scoring::CandidateChange;
use sentinel_agent::shadow::ShadowWindow;
use sentinel_agent::update::LoadedModel;
use sentinel_protocol::{AlarmState, TrainerKey, N_CHANNELS};

mod common;
use common::{core, loaded, manifest, metrics, observer};

const PERIOD_NS: u64 = 10_000_000;

/// Version `version` of a random model whose threshold is `threshold`.
fn model(version: u64, threshold: f32) -> LoadedModel {
    let mut m = manifest(version);
    m.calibration.threshold = threshold;
    loaded(m, &TrainerKey::from_seed([9; 32]))
}

fn frame(i: u64) -> [f32; N_CHANNELS] {
    // A burst in the middle that production's threshold (0) sees as anomalous.
    let burst = if (150..190).contains(&i) { 40.0 } else { 1.0 };
    std::array::from_fn(|c| burst * ((i as f32) * 0.1 + c as f32).sin())
}

/// What production did: (window, score bits) and alarm transitions (window end, raised?).
type Production = (Vec<(u64, u32)>, Vec<(u64, bool)>);

/// Streams 400 frames scored by production v1 (threshold 0); before frame `at`, the candidate
/// becomes `candidate` (`None`: dropped).
fn stream(
    metrics: AgentMetrics,
    mut changes: Vec<(u64, Option<LoadedModel>)>,
) -> (Production, Vec<ShadowWindow>) {
    let mut core = core();
    let observer = observer(metrics);
    let mut production = Some(model(1, 0.0));
    let mut scored = Vec::new();
    let mut alarms = Vec::new();
    let mut shadowed = Vec::new();
    changes.reverse();
    for i in 0..400u64 {
        while changes.last().is_some_and(|(at, _)| *at == i) {
            core.change_candidate(match changes.pop().unwrap().1 {
                Some(model) => CandidateChange::Load(Box::new(model)),
                None => CandidateChange::Drop { version: u64::MAX },
            });
        }
        let out = core.push(&frame(i), i * PERIOD_NS, || production.take());
        observer.observe(&out);
        if let Some(s) = out.scored {
            scored.push((s.index, s.score.to_bits()));
        }
        if let Some(a) = out.alarm {
            alarms.push((a.window_end_ns, a.state == AlarmState::Raised));
        }
        shadowed.extend(out.shadow.map(|s| s.note.window));
    }
    ((scored, alarms), shadowed)
}

#[test]
fn a_candidate_shadows_every_window_and_production_is_unchanged_by_it() {
    let (alone, none) = stream(metrics(), vec![]);
    assert!(none.is_empty());
    assert!(!alone.1.is_empty(), "the burst raises a production alarm");

    // v2 (flags everything) from frame 50, replaced by v3 (flags nothing) at 205, dropped at 300.
    let m = metrics();
    let (shadowed_run, shadow) = stream(
        m.clone(),
        vec![
            (50, Some(model(2, f32::MIN))),
            (205, Some(model(3, f32::MAX))),
            (300, None),
        ],
    );
    assert_eq!(
        shadowed_run, alone,
        "production scored and alarmed exactly as without a candidate"
    );

    // Windows end on frames 29, 39, …; window k ends on frame 29 + 10 k.
    let versions: Vec<(u64, u64)> = shadow.iter().map(|w| (w.index, w.version)).collect();
    let expected: Vec<(u64, u64)> = (3..28)
        .map(|k| (k, if 29 + 10 * k < 205 { 2 } else { 3 }))
        .collect();
    assert_eq!(
        versions, expected,
        "every window while loaded, none after the drop"
    );
    let v2: Vec<&ShadowWindow> = shadow.iter().filter(|w| w.version == 2).collect();
    assert!(v2.iter().all(|w| w.anomalous));
    assert!(v2.last().unwrap().would_alarm, "its hysteresis would alarm");
    assert_eq!(v2.iter().filter(|w| w.would_raise).count(), 1);
    assert!(shadow
        .iter()
        .filter(|w| w.version == 3)
        .all(|w| !w.anomalous && !w.would_alarm));
    // Agreement: a candidate agrees where it calls the window as production (threshold 0) did.
    let production: std::collections::BTreeMap<u64, f32> = alone
        .0
        .iter()
        .map(|(k, bits)| (*k, f32::from_bits(*bits)))
        .collect();
    for w in &shadow {
        assert_eq!(
            w.agrees,
            w.anomalous == (production[&w.index] > 0.0),
            "{w:?}"
        );
    }

    assert_eq!(m.candidate_windows.get(), shadow.len() as u64);
    assert_eq!(m.candidate_would_raise.get(), 1);
    assert_eq!(m.candidate_version.get(), 0, "dropped");
    assert_eq!(
        m.candidate_flagged.get(),
        v2.len() as u64,
        "v2 flagged all its windows, v3 none"
    );
    let agreed = shadow.iter().filter(|w| w.agrees).count() as u64;
    assert_eq!(m.candidate_agreed.get(), agreed);
    assert!(agreed > 0 && agreed < shadow.len() as u64);
}

/// The candidate task's orders, as the scoring thread applies them between frames: the same
/// candidate sent again keeps its tally; a withdrawal of an older version than the one in
/// shadow leaves it; a production model at the candidate's version (its promotion) ends it.
#[test]
fn a_resent_candidate_keeps_its_tally_and_only_its_own_withdrawal_or_promotion_drops_it() {
    let m = metrics();
    let observer = observer(m.clone());
    let mut core = core();
    let mut production = Some(model(1, 0.0));
    let mut i = 0u64;
    let mut run = |core: &mut sentinel_agent::scoring::ScoringCore,
                   frames: u64,
                   production: &mut Option<LoadedModel>| {
        for _ in 0..frames {
            let out = core.push(&frame(i), i * PERIOD_NS, || production.take());
            observer.observe(&out);
            i += 1;
        }
    };
    core.change_candidate(CandidateChange::Load(Box::new(model(3, 0.0))));
    run(&mut core, 100, &mut production);
    let before = core.candidate().unwrap().tally().windows;
    assert!(before > 0);
    assert_eq!(m.candidate_version.get(), 3);

    // Sent again after a reconnect: the same candidate, its tally goes on.
    core.change_candidate(CandidateChange::Load(Box::new(model(3, 0.0))));
    run(&mut core, 50, &mut production);
    assert!(core.candidate().unwrap().tally().windows > before);

    // An older candidate's withdrawal (the trainer sent v3 since) leaves v3 in shadow.
    core.change_candidate(CandidateChange::Drop { version: 2 });
    run(&mut core, 10, &mut production);
    assert_eq!(core.candidate().map(|c| c.version()), Some(3));

    // A newer candidate replaces it and starts its own tally.
    core.change_candidate(CandidateChange::Load(Box::new(model(4, 0.0))));
    run(&mut core, 10, &mut production);
    assert_eq!(core.candidate().map(|c| c.version()), Some(4));
    assert!(core.candidate().unwrap().tally().windows <= 1);
    assert_eq!(m.candidate_version.get(), 4);

    // Its promotion: production v4 arrives, the candidate leaves shadow.
    let mut promoted = Some(model(4, 0.0));
    run(&mut core, 20, &mut promoted);
    assert!(promoted.is_none() && core.candidate().is_none());
    assert_eq!(m.candidate_version.get(), 0);
    assert_eq!(m.model_version.get(), 4);
}
