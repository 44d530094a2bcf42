//! The uplink: every torque chunk from the scoring thread is held (in [`OfflineBuffer`], and on
//! disk in [`Spill`]) until the trainer acknowledges it stored it, and sent while a trainer
//! listens. The fleet session comes from [`super::session`], whenever it opens.

use sentinel_protocol::clock::unix_now_ns;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use sentinel_protocol::{decode, encode, RobotId, StoredAck, TorqueChunk};
use tokio::sync::{mpsc, watch};
use zenoh::qos::CongestionControl;
use zenoh::Session;

use super::SessionSlot;
use crate::live::LiveView;
use crate::metrics::AgentMetrics;
use crate::offline_buffer::{Dropped, Held, OfflineBuffer};
use crate::spill::Spill;

/// How often the uplink re-checks whether a trainer is listening.
const LINK_CHECK: Duration = Duration::from_millis(100);
/// A chunk sent and not acknowledged this long is sent again (the trainer drops duplicates):
/// longer than Zenoh's 10 s lease, so a link that dies silently is also declared lost first.
const ACK_TIMEOUT_NS: u64 = 12_000_000_000;
/// After the source ends, how long buffered frames wait for a trainer before the agent exits.
const FINAL_DRAIN: Duration = Duration::from_secs(30);

/// How the uplink holds what a trainer has not stored yet.
#[derive(Debug, Clone)]
pub(crate) struct Holding {
    /// Most frames held.
    pub max_frames: u64,
    /// Longest a chunk is held, ns.
    pub max_age_ns: u64,
    /// The copy on disk (none: memory only, e.g. the directory could not be made).
    pub spill: Option<Spill>,
}

/// The uplink's two keys.
pub(crate) struct UplinkKeys {
    /// Where chunks go.
    pub torque: String,
    /// Where the trainer's [`StoredAck`]s come from.
    pub ack: String,
}

/// Holds every chunk until a trainer acknowledges it stored it, sends while a trainer listens,
/// and spills to disk what it holds (the rules are [`OfflineBuffer`]'s). Each time the trainer
/// becomes reachable, bumps `reachable`. Returns once the source ended and everything it sent
/// was acknowledged (or [`FINAL_DRAIN`] passed: what is left stays on disk for the next run).
#[allow(clippy::too_many_arguments)]
pub(crate) async fn uplink(
    mut slot: SessionSlot,
    keys: UplinkKeys,
    robot: RobotId,
    mut rx: mpsc::UnboundedReceiver<TorqueChunk>,
    holding: Holding,
    metrics: AgentMetrics,
    view: Arc<LiveView>,
    reachable: watch::Sender<u64>,
) {
    let mut buffer = OfflineBuffer::new(holding.max_frames, holding.max_age_ns, ACK_TIMEOUT_NS);
    let spill = holding.spill;
    let mut outbox = Outbox {
        spill: spill.clone(),
        metrics: metrics.clone(),
    };
    if let Some(spill) = &spill {
        outbox.read_back(spill, &mut buffer);
    }
    let mut publisher = None;
    let mut acks = None;
    let mut check = tokio::time::interval(LINK_CHECK);
    let mut source_done = false;
    let mut done_at: Option<Instant> = None;
    loop {
        tokio::select! {
            chunk = rx.recv(), if !source_done => match chunk {
                Some(chunk) => outbox.take(chunk, &mut buffer),
                None => source_done = true,
            },
            sample = next_sample(&acks) => {
                let ack = sample.and_then(|s| stored_ack(&s.payload().to_bytes(), &robot, &metrics));
                if let Some(ack) = ack {
                    let freed = buffer.ack(&ack);
                    metrics.frames_acknowledged.inc_by(freed.frames);
                    outbox.forget(&freed.chunks);
                }
            }
            _ = check.tick() => {
                if publisher.is_none() {
                    let session = slot.borrow_and_update().clone();
                    if let Some(session) = session {
                        publisher = declare_torque_publisher(&session, &keys.torque).await;
                        acks = match session.declare_subscriber(&keys.ack).await {
                            Ok(s) => Some(s),
                            Err(e) => {
                                tracing::error!(error = %e, "subscribing to stored acknowledgements");
                                None
                            }
                        };
                    }
                }
                let now = match &publisher {
                    Some(p) => p.matching_status().await.map(|s| s.matching()).unwrap_or(false),
                    None => false,
                };
                let change = buffer.set_link(now);
                if change.changed {
                    metrics.zenoh_connected.set(now as i64);
                    view.connected.store(now, Ordering::Relaxed);
                    if now {
                        tracing::info!(held = buffer.held_frames(), resent = change.requeued_chunks, "trainer reachable");
                        reachable.send_modify(|n| *n += 1);
                    } else {
                        metrics.trainer_link_losses.inc();
                        view.trainer_link_losses.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("no trainer subscribed (router down?): holding frames");
                    }
                }
                let expired = buffer.expire(unix_now_ns());
                outbox.dropped(expired);
            }
        }
        if let Some(p) = &publisher {
            let now = unix_now_ns();
            while let Some(chunk) = buffer.next_to_send(now) {
                let bytes = match encode(&chunk) {
                    Ok(b) => b,
                    Err(e) => {
                        tracing::error!(error = %e, "a chunk failed validation; dropped");
                        let gone = buffer.ack(&StoredAck {
                            robot: chunk.robot.clone(),
                            stream: chunk.stream,
                            next_seq: chunk.seq + 1,
                        });
                        outbox.forget(&gone.chunks);
                        continue;
                    }
                };
                if let Err(e) = p.put(bytes).await {
                    tracing::warn!(error = %e, "put failed; keeping the chunk");
                    break;
                }
                if let Some(sent) = buffer.sent(chunk.stream, chunk.seq, now) {
                    if sent.resend {
                        metrics.frames_resent.inc_by(sent.frames);
                    } else {
                        metrics.frames_published.inc_by(sent.frames);
                    }
                }
            }
        }
        metrics.frames_buffered.set(buffer.held_frames() as i64);
        view.frames_buffered
            .store(buffer.held_frames(), Ordering::Relaxed);
        if source_done {
            let waited = *done_at.get_or_insert_with(Instant::now);
            if buffer.is_empty() {
                return;
            }
            if waited.elapsed() > FINAL_DRAIN {
                tracing::warn!(
                    frames = buffer.held_frames(),
                    spilled = spill.is_some(),
                    "source ended; frames not acknowledged by a trainer (kept on disk for the next run)"
                );
                return;
            }
        }
    }
}

type AckSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

async fn next_sample(subscriber: &Option<AckSubscriber>) -> Option<zenoh::sample::Sample> {
    match subscriber {
        Some(s) => s.recv_async().await.ok(),
        None => std::future::pending().await,
    }
}

/// A stored acknowledgement for `robot` in `payload`, or `None` for anything else (logged and
/// counted in `acks_refused`): nothing is freed on a malformed or foreign one.
fn stored_ack(payload: &[u8], robot: &RobotId, metrics: &AgentMetrics) -> Option<StoredAck> {
    match decode::<StoredAck>(payload) {
        Ok(ack) if &ack.robot == robot => Some(ack),
        Ok(ack) => {
            metrics.ack_refused("other_robot").inc();
            tracing::warn!(robot = %ack.robot, "a stored acknowledgement for another robot; ignored");
            None
        }
        Err(e) => {
            metrics.ack_refused("malformed").inc();
            tracing::warn!(error = %e, "malformed stored acknowledgement; ignored");
            None
        }
    }
}

/// The uplink's bookkeeping around the buffer: the copy on disk and the drop counters.
struct Outbox {
    spill: Option<Spill>,
    metrics: AgentMetrics,
}

impl Outbox {
    /// What an earlier run left on disk goes first.
    fn read_back(&mut self, spill: &Spill, buffer: &mut OfflineBuffer) {
        let loaded = match spill.load() {
            Ok(l) => l,
            Err(e) => {
                tracing::error!(error = %e, "reading the spilled chunks back");
                return;
            }
        };
        let mut bad = loaded.unreadable as u64;
        let mut frames = 0;
        for (held, bytes) in loaded.chunks {
            match decode::<TorqueChunk>(&bytes) {
                Ok(chunk) => {
                    frames += chunk.frame_count as u64;
                    let dropped = buffer.push(chunk, held.arrived_ns);
                    self.dropped(dropped);
                }
                Err(e) => {
                    tracing::warn!(error = %e, "a spilled chunk does not decode; removed");
                    spill.remove(&held);
                    bad += 1;
                }
            }
        }
        self.metrics.spill_unreadable.inc_by(bad);
        if frames > 0 {
            tracing::info!(frames, "chunks of an earlier run read back; they go first");
        }
    }

    /// Holds a new chunk, on disk too.
    fn take(&mut self, chunk: TorqueChunk, buffer: &mut OfflineBuffer) {
        let arrived_ns = unix_now_ns();
        if let Some(spill) = &self.spill {
            let held = Held {
                arrived_ns,
                stream: chunk.stream,
                seq: chunk.seq,
            };
            let written = encode(&chunk)
                .map_err(|e| e.to_string())
                .and_then(|bytes| spill.write(&held, &bytes).map_err(|e| e.to_string()));
            if let Err(e) = written {
                // Still held in memory: only an agent restart would lose it.
                tracing::warn!(error = %e, "spilling a chunk to disk failed");
                self.metrics.spill_failures.inc();
            }
        }
        let dropped = buffer.push(chunk, arrived_ns);
        self.dropped(dropped);
    }

    fn dropped(&mut self, dropped: Dropped) {
        if dropped.frames > 0 {
            tracing::warn!(
                frames = dropped.frames,
                "buffer full or too old: oldest frames dropped"
            );
        }
        self.metrics.frames_dropped.inc_by(dropped.frames);
        self.forget(&dropped.chunks);
    }

    fn forget(&mut self, chunks: &[Held]) {
        if let Some(spill) = &self.spill {
            for held in chunks {
                spill.remove(held);
            }
        }
    }
}

async fn declare_torque_publisher(
    session: &Session,
    key: &str,
) -> Option<zenoh::pubsub::Publisher<'static>> {
    match session
        .declare_publisher(key.to_owned())
        .congestion_control(CongestionControl::Block)
        .reliability(zenoh::qos::Reliability::Reliable)
        .await
    {
        Ok(p) => Some(p),
        Err(e) => {
            tracing::error!(error = %e, "declaring the torque publisher");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sentinel_protocol::ChannelLayout;

    fn chunk(seq: u64) -> TorqueChunk {
        TorqueChunk {
            robot: RobotId::new("arm-01").unwrap(),
            stream: 5,
            seq,
            oldest_unacked_seq: seq,
            first_frame: seq * 50,
            timestamp_ns: 0,
            sample_rate_hz: 100.0,
            channels: ChannelLayout::STANDARD,
            frame_count: 50,
            frames: vec![0.0; 50 * 12],
        }
    }

    #[test]
    fn only_a_well_formed_acknowledgement_for_this_robot_frees_anything() {
        let robot = RobotId::new("arm-01").unwrap();
        let mut registry = prometheus_client::registry::Registry::default();
        let metrics = AgentMetrics::register(&mut registry, &robot);
        let ack = |robot: &str| StoredAck {
            robot: RobotId::new(robot).unwrap(),
            stream: 5,
            next_seq: 3,
        };
        let own = encode(&ack("arm-01")).unwrap();
        assert_eq!(stored_ack(&own, &robot, &metrics), Some(ack("arm-01")));
        let foreign = encode(&ack("arm-02")).unwrap();
        assert_eq!(stored_ack(&foreign, &robot, &metrics), None);
        assert_eq!(stored_ack(&own[..own.len() - 1], &robot, &metrics), None);
        assert_eq!(stored_ack(b"not a message", &robot, &metrics), None);
        assert_eq!(metrics.ack_refused("other_robot").get(), 1);
        assert_eq!(metrics.ack_refused("malformed").get(), 2);
        // A foreign acknowledgement frees nothing, even for a stream and seq the buffer holds.
        let mut buffer = OfflineBuffer::new(1000, u64::MAX, ACK_TIMEOUT_NS);
        let mut outbox = Outbox {
            spill: None,
            metrics: metrics.clone(),
        };
        for seq in 0..3 {
            outbox.take(chunk(seq), &mut buffer);
        }
        if let Some(a) = stored_ack(&foreign, &robot, &metrics) {
            buffer.ack(&a);
        }
        assert_eq!(buffer.held_frames(), 150);
    }

    #[test]
    fn spilled_chunks_come_back_first_and_a_file_that_no_longer_decodes_is_removed_and_counted() {
        let dir = tempfile::tempdir().unwrap();
        let spill = Spill::open(dir.path()).unwrap();
        let key = |seq| Held {
            arrived_ns: 100 + seq,
            stream: 5,
            seq,
        };
        spill.write(&key(0), &encode(&chunk(0)).unwrap()).unwrap();
        spill.write(&key(1), b"SN\x04\x01 torn by a crash").unwrap();
        spill.write(&key(2), &encode(&chunk(2)).unwrap()).unwrap();
        let mut registry = prometheus_client::registry::Registry::default();
        let metrics = AgentMetrics::register(&mut registry, &RobotId::new("arm-01").unwrap());
        let mut outbox = Outbox {
            spill: Some(spill.clone()),
            metrics: metrics.clone(),
        };
        let mut buffer = OfflineBuffer::new(1000, u64::MAX, ACK_TIMEOUT_NS);
        outbox.read_back(&spill, &mut buffer);
        assert_eq!(buffer.held_frames(), 100, "the two whole chunks");
        assert_eq!(metrics.spill_unreadable.get(), 1);
        assert_eq!(
            spill.load().unwrap().chunks.len(),
            2,
            "the bad file is gone"
        );
        buffer.set_link(true);
        assert_eq!(buffer.next_to_send(200).map(|c| c.seq), Some(0));
    }
}
