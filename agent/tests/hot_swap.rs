//! A model swap happens between two windows: across any number of swaps, every window cut from
//! the stream is scored exactly once, by the newest model that had arrived when it completed,
//! and no window is split between two models. Driven through the scoring core, as the scoring
//! thread drives it, without a network.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::sync::mpsc;

use sentinel_agent::metrics::AgentMetrics;
use sentinel_agent::scoring::ScoredWindow;
use sentinel_agent::update::LoadedModel;
use sentinel_protocol::{TrainerKey, N_CHANNELS};

mod common;
use common::{core, loaded, manifest, metrics, observer, LENGTH, STRIDE};

const PERIOD_NS: u64 = 10_000_000;

fn model(version: u64, key: &TrainerKey) -> LoadedModel {
    loaded(manifest(version), key)
}

fn frame(i: u64) -> [f32; N_CHANNELS] {
    std::array::from_fn(|c| ((i as f32) * 0.1 + c as f32).sin())
}

/// Streams `frames` frames; before frame `at`, each `(at, model)` is handed to the swap channel.
/// Returns every scored window and how many windows completed before any model arrived.
fn stream(frames: u64, arrivals: Vec<(u64, LoadedModel)>) -> (Vec<ScoredWindow>, usize) {
    stream_observed(frames, arrivals, &metrics())
}

/// [`stream`], each outcome counted into `metrics` by the agent's observer.
fn stream_observed(
    frames: u64,
    mut arrivals: Vec<(u64, LoadedModel)>,
    metrics: &AgentMetrics,
) -> (Vec<ScoredWindow>, usize) {
    let (tx, rx) = mpsc::channel();
    let mut core = core();
    let observer = observer(metrics.clone());
    let mut scored = Vec::new();
    let mut learning = 0;
    arrivals.sort_by_key(|(at, _)| *at);
    let mut arrivals = arrivals.into_iter().peekable();
    for i in 0..frames {
        while let Some((_, m)) = arrivals.next_if(|(at, _)| *at == i) {
            tx.send(m).unwrap();
        }
        let out = core.push(&frame(i), i * PERIOD_NS, || rx.try_recv().ok());
        observer.observe(&out);
        assert!(out.rejected.is_none());
        if let Some(s) = out.scored {
            scored.push(s);
        }
        learning += usize::from(out.learning);
    }
    (scored, learning)
}

fn windows_in(frames: u64) -> usize {
    (frames as usize - LENGTH) / STRIDE + 1
}

#[test]
fn no_window_is_missed_or_scored_twice_across_swaps() {
    let key = TrainerKey::from_seed([9; 32]);
    // v1 arrives mid-stream; v2 and v3 arrive while one window is being cut (v2 is never
    // used: both are waiting when that window completes, and the newest wins).
    let frames = 400;
    let metrics = metrics();
    let (scored, learning) = stream_observed(
        frames,
        vec![
            (55, model(1, &key)),
            (203, model(2, &key)),
            (207, model(3, &key)),
        ],
        &metrics,
    );
    assert_eq!(
        learning + scored.len(),
        windows_in(frames),
        "every window accounted for"
    );
    let indices: Vec<u64> = scored.iter().map(|s| s.index).collect();
    let expected: Vec<u64> = (learning as u64..windows_in(frames) as u64).collect();
    assert_eq!(indices, expected, "consecutive, none twice, none missed");
    // The window that completes with frame 59 (the first after v1 arrived) is v1's.
    assert_eq!(scored[0].version, 1);
    assert_eq!(scored[0].end_ns, 59 * PERIOD_NS);
    // Windows end on frames 29, 39, …: the one ending at 209 is the first v3 scores.
    let first_v3 = scored.iter().position(|s| s.version == 3).unwrap();
    assert_eq!(scored[first_v3].end_ns, 209 * PERIOD_NS);
    assert_eq!(scored[first_v3 - 1].version, 1);
    assert!(scored[first_v3..].iter().all(|s| s.version == 3));
    assert!(
        scored.iter().all(|s| s.version != 2),
        "v2 was superseded before it scored"
    );
    // Each window spans exactly LENGTH frames: a swap never shortens or joins windows.
    assert!(scored
        .iter()
        .all(|s| s.end_ns - s.start_ns == (LENGTH as u64 - 1) * PERIOD_NS));
    // The observer counted exactly what the core reported.
    assert_eq!(metrics.frames_read.get(), frames);
    assert_eq!(metrics.windows_scored.get(), scored.len() as u64);
    assert_eq!(metrics.model_version.get(), 3, "the model in use");
    assert_eq!(
        metrics.last_score.get(),
        f64::from(scored.last().unwrap().score)
    );
}

#[test]
fn the_same_stream_scores_the_same_with_or_without_an_earlier_swap() {
    let key = TrainerKey::from_seed([9; 32]);
    // A model that arrives at frame 0 and the same model arriving later score the windows
    // after the later arrival identically: swapping carries no state across.
    let (early, _) = stream(300, vec![(0, model(4, &key))]);
    let (late, _) = stream(300, vec![(0, model(1, &key)), (150, model(4, &key))]);
    let tail = |v: &[ScoredWindow]| -> Vec<(u64, u32)> {
        v.iter()
            .filter(|s| s.version == 4 && s.index >= 14)
            .map(|s| (s.index, s.score.to_bits()))
            .collect()
    };
    assert!(!tail(&late).is_empty());
    assert_eq!(tail(&early), tail(&late));
}
