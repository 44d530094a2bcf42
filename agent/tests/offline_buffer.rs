//! The uplink's offline buffer: what waits, what is sent, what is sent again after a lost link
//! and what is dropped when the buffer is full. Time is passed in, so nothing sleeps.

#![allow(clippy::unwrap_used)] // tests fail loudly by design

use std::time::{Duration, Instant};

use sentinel_agent::offline_buffer::{OfflineBuffer, Sent};

const GRACE: Duration = Duration::from_secs(3);

/// Sends everything the buffer offers at `now`; returns the chunk ids in order.
fn drain(buffer: &mut OfflineBuffer, now: Instant) -> Vec<u8> {
    let mut ids = Vec::new();
    while let Some(bytes) = buffer.next_to_send() {
        ids.push(bytes[0]);
        buffer.sent(now).expect("a chunk was offered");
    }
    ids
}

#[test]
fn nothing_is_offered_while_the_link_is_down_and_everything_in_order_once_it_is_up() {
    let mut buffer = OfflineBuffer::new(1000, GRACE);
    for id in 0..4 {
        assert_eq!(buffer.push(vec![id], 50), 0);
    }
    assert_eq!(buffer.next_to_send(), None);
    assert_eq!(buffer.sent(Instant::now()), None, "nothing was offered");
    assert_eq!(buffer.pending_frames(), 200);
    let change = buffer.set_link(true);
    assert!(change.changed);
    assert_eq!(change.requeued_chunks, 0);
    assert_eq!(drain(&mut buffer, Instant::now()), [0, 1, 2, 3]);
    assert!(buffer.is_empty());
    assert_eq!(buffer.pending_frames(), 0);
    assert!(!buffer.set_link(true).changed, "no change, no requeue");
}

#[test]
fn chunks_sent_just_before_a_lost_link_are_sent_again_first() {
    let t0 = Instant::now();
    let mut buffer = OfflineBuffer::new(1000, GRACE);
    buffer.set_link(true);
    buffer.push(vec![0], 50);
    assert_eq!(drain(&mut buffer, t0), [0]);
    buffer.push(vec![1], 50);
    buffer.push(vec![2], 50);
    // Chunk 1 and 2 go out 5 s later: chunk 0 is then older than the grace and forgotten.
    assert_eq!(drain(&mut buffer, t0 + Duration::from_secs(5)), [1, 2]);
    let down = buffer.set_link(false);
    assert!(down.changed);
    buffer.push(vec![3], 50);
    assert_eq!(buffer.next_to_send(), None);
    let up = buffer.set_link(true);
    assert_eq!(up.requeued_chunks, 2);
    assert_eq!(up.dropped_frames, 0);
    let mut sends = Vec::new();
    while let Some(bytes) = buffer.next_to_send() {
        let id = bytes[0];
        let Sent { frames, resend } = buffer.sent(t0 + Duration::from_secs(6)).unwrap();
        sends.push((id, frames, resend));
    }
    assert_eq!(sends, [(1, 50, true), (2, 50, true), (3, 50, false)]);
}

#[test]
fn a_full_buffer_drops_the_oldest_frames_and_says_how_many() {
    let mut buffer = OfflineBuffer::new(120, GRACE);
    assert_eq!(buffer.push(vec![0], 50), 0);
    assert_eq!(buffer.push(vec![1], 50), 0);
    assert_eq!(buffer.push(vec![2], 50), 50, "chunk 0 makes room");
    assert_eq!(buffer.pending_frames(), 100);
    buffer.set_link(true);
    assert_eq!(drain(&mut buffer, Instant::now()), [1, 2]);
}

#[test]
fn requeued_chunks_count_against_the_bound_too() {
    let now = Instant::now();
    let mut buffer = OfflineBuffer::new(100, GRACE);
    buffer.set_link(true);
    buffer.push(vec![0], 50);
    buffer.push(vec![1], 50);
    assert_eq!(drain(&mut buffer, now), [0, 1]);
    buffer.set_link(false);
    buffer.push(vec![2], 50);
    buffer.push(vec![3], 50);
    // Two requeued chunks and two new ones: 200 frames for 100 places, the oldest go.
    let up = buffer.set_link(true);
    assert_eq!((up.requeued_chunks, up.dropped_frames), (2, 100));
    assert_eq!(drain(&mut buffer, now), [2, 3]);
}
