//! The uplink's buffer: what is held until a trainer acknowledges it, what is sent again (after
//! a lost link, after an ack timeout), what an acknowledgement frees and what is dropped (full,
//! too old). Time is passed in, so nothing sleeps.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use sentinel_agent::offline_buffer::{OfflineBuffer, Sent};
use sentinel_protocol::{ChannelLayout, RobotId, StoredAck, TorqueChunk};

const S: u64 = 1_000_000_000;
const ACK_TIMEOUT: u64 = 12 * S;
const DAY: u64 = 86_400 * S;
const STREAM: u64 = 7;

fn chunk(stream: u64, seq: u64) -> TorqueChunk {
    TorqueChunk {
        robot: RobotId::new("arm-01").unwrap(),
        stream,
        seq,
        oldest_unacked_seq: seq,
        first_frame: seq * 50,
        timestamp_ns: seq * 500_000_000,
        sample_rate_hz: 100.0,
        channels: ChannelLayout::STANDARD,
        frame_count: 50,
        frames: vec![0.0; 50 * 12],
    }
}

fn ack(next_seq: u64) -> StoredAck {
    StoredAck {
        robot: RobotId::new("arm-01").unwrap(),
        stream: STREAM,
        next_seq,
    }
}

/// Sends everything the buffer offers at `now`; returns (seq, oldest_unacked_seq, resend).
fn drain(buffer: &mut OfflineBuffer, now: u64) -> Vec<(u64, u64, bool)> {
    let mut sent = Vec::new();
    while let Some(c) = buffer.next_to_send(now) {
        let Sent { resend, .. } = buffer.sent(c.stream, c.seq, now).unwrap();
        sent.push((c.seq, c.oldest_unacked_seq, resend));
    }
    sent
}

fn seqs(sent: &[(u64, u64, bool)]) -> Vec<u64> {
    sent.iter().map(|s| s.0).collect()
}

#[test]
fn nothing_is_offered_while_the_link_is_down_and_everything_in_order_once_it_is_up() {
    let mut buffer = OfflineBuffer::new(1000, DAY, ACK_TIMEOUT);
    for seq in 0..4 {
        assert_eq!(buffer.push(chunk(STREAM, seq), seq).frames, 0);
    }
    assert_eq!(buffer.next_to_send(10), None);
    assert_eq!(buffer.held_frames(), 200);
    let change = buffer.set_link(true);
    assert!(change.changed);
    assert_eq!(seqs(&drain(&mut buffer, 10)), [0, 1, 2, 3]);
    assert!(
        !buffer.is_empty(),
        "sent is not stored: held until acknowledged"
    );
    assert_eq!((buffer.held_frames(), buffer.unsent_frames()), (200, 0));
    assert!(!buffer.set_link(true).changed);
}

#[test]
fn an_acknowledgement_frees_exactly_what_it_covers() {
    let mut buffer = OfflineBuffer::new(1000, DAY, ACK_TIMEOUT);
    buffer.set_link(true);
    for seq in 0..4 {
        buffer.push(chunk(STREAM, seq), seq);
    }
    buffer.push(chunk(99, 0), 10);
    drain(&mut buffer, 20);
    let freed = buffer.ack(&ack(2));
    assert_eq!(freed.frames, 100);
    assert_eq!(
        freed.chunks.iter().map(|h| h.seq).collect::<Vec<_>>(),
        [0, 1]
    );
    assert_eq!(
        buffer.held_frames(),
        150,
        "seq 2, 3 and the other stream's chunk"
    );
    // A repeated or stale acknowledgement frees nothing more.
    assert_eq!(buffer.ack(&ack(1)).frames, 0);
    assert_eq!(buffer.ack(&ack(4)).frames, 100);
    assert_eq!(buffer.held_frames(), 50);
}

#[test]
fn after_a_reconnect_everything_unacknowledged_is_sent_again_oldest_first() {
    let mut buffer = OfflineBuffer::new(1000, DAY, ACK_TIMEOUT);
    buffer.set_link(true);
    for seq in 0..3 {
        buffer.push(chunk(STREAM, seq), seq);
    }
    drain(&mut buffer, 5);
    buffer.ack(&ack(1));
    assert!(buffer.set_link(false).changed);
    buffer.push(chunk(STREAM, 3), 6);
    assert_eq!(buffer.next_to_send(7), None);
    let up = buffer.set_link(true);
    assert_eq!(up.requeued_chunks, 2);
    // 1 and 2 were lost with the link (never acknowledged): again, and first; each says the
    // oldest seq still held is 1.
    assert_eq!(
        drain(&mut buffer, 8),
        [(1, 1, true), (2, 1, true), (3, 1, false)]
    );
}

#[test]
fn a_silent_partition_is_covered_by_the_ack_timeout() {
    let mut buffer = OfflineBuffer::new(1000, DAY, ACK_TIMEOUT);
    buffer.set_link(true);
    buffer.push(chunk(STREAM, 0), 0);
    assert_eq!(seqs(&drain(&mut buffer, S)), [0]);
    // The link never looked down, but no acknowledgement came.
    assert_eq!(buffer.next_to_send(S + ACK_TIMEOUT - 1), None);
    assert_eq!(drain(&mut buffer, S + ACK_TIMEOUT), [(0, 0, true)]);
    buffer.ack(&ack(1));
    assert!(buffer.is_empty());
}

#[test]
fn a_full_buffer_drops_the_oldest_and_the_trainer_is_told_to_pass_over_them() {
    let mut buffer = OfflineBuffer::new(120, DAY, ACK_TIMEOUT);
    assert_eq!(buffer.push(chunk(STREAM, 0), 0).frames, 0);
    assert_eq!(buffer.push(chunk(STREAM, 1), 1).frames, 0);
    let dropped = buffer.push(chunk(STREAM, 2), 2);
    assert_eq!(dropped.frames, 50, "chunk 0 makes room");
    assert_eq!(dropped.chunks[0].seq, 0);
    buffer.set_link(true);
    // The trainer never sees seq 0: each chunk says the oldest held is 1.
    assert_eq!(drain(&mut buffer, 3), [(1, 1, false), (2, 1, false)]);
}

#[test]
fn chunks_held_longer_than_the_age_bound_are_dropped() {
    let mut buffer = OfflineBuffer::new(1000, 60 * S, ACK_TIMEOUT);
    buffer.push(chunk(STREAM, 0), 0);
    buffer.push(chunk(STREAM, 1), 30 * S);
    assert_eq!(buffer.expire(60 * S).frames, 0);
    let dropped = buffer.expire(61 * S);
    assert_eq!((dropped.frames, dropped.chunks[0].seq), (50, 0));
    assert_eq!(buffer.held_frames(), 50);
}

#[test]
fn chunks_read_back_from_disk_keep_their_place_before_new_ones() {
    let mut buffer = OfflineBuffer::new(1000, DAY, ACK_TIMEOUT);
    // A new run's first chunk arrives before the old run's chunks are pushed back.
    buffer.push(chunk(2, 0), 100);
    buffer.push(chunk(1, 5), 10);
    buffer.push(chunk(1, 6), 20);
    buffer.set_link(true);
    let order: Vec<(u64, u64)> = std::iter::from_fn(|| {
        let c = buffer.next_to_send(200)?;
        buffer.sent(c.stream, c.seq, 200);
        Some((c.stream, c.seq))
    })
    .collect();
    assert_eq!(order, [(1, 5), (1, 6), (2, 0)]);
}

#[test]
fn a_wall_clock_stepped_back_never_tells_the_trainer_to_pass_over_held_chunks() {
    let mut buffer = OfflineBuffer::new(1000, DAY, ACK_TIMEOUT);
    buffer.set_link(true);
    for seq in 0..3 {
        buffer.push(chunk(STREAM, seq), 100 * S + seq);
    }
    // Sent, not yet acknowledged (the trainer is restarting).
    assert_eq!(seqs(&drain(&mut buffer, 100 * S + 3)), [0, 1, 2]);
    // NTP steps the host clock back 12 s: the next chunk looks older than the held ones.
    buffer.push(chunk(STREAM, 3), 88 * S);
    let next = buffer.next_to_send(88 * S).unwrap();
    assert_eq!(next.seq, 3);
    assert_eq!(
        next.oldest_unacked_seq, 0,
        "seqs 0-2 are still held: the trainer must not acknowledge past them"
    );
}
