//! The store against real files: kills, truncation, quarantine, foreign shapes, memory bounds.

use super::*;
use sentinel_protocol::{encode, ChannelLayout, InputSet, RobotId, N_CHANNELS};
use std::path::Path;

fn torques() -> InputChannels {
    InputSet::Torques.channels()
}

fn chunk(stream: u64, seq: u64, first: u64, n: u32) -> TorqueChunk {
    TorqueChunk {
        robot: RobotId::new("arm-01").unwrap(),
        stream,
        seq,
        oldest_unacked_seq: 0,
        first_frame: first,
        timestamp_ns: first * 10_000_000,
        sample_rate_hz: 100.0,
        channels: ChannelLayout::STANDARD,
        frame_count: n,
        frames: (0..n as usize * N_CHANNELS)
            .map(|i| (first as usize * N_CHANNELS + i) as f32)
            .collect(),
    }
}

fn put(store: &mut RobotStore, c: &TorqueChunk) -> Result<(), Refused> {
    store.insert(c, &encode(c).unwrap()).unwrap()
}

#[test]
fn survives_a_kill_and_deduplicates_across_restarts() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &torques(), 3, usize::MAX).unwrap();
        for seq in 0..5 {
            assert_eq!(put(&mut store, &chunk(1, seq, seq * 50, 50)), Ok(()));
        }
        assert!(matches!(
            put(&mut store, &chunk(1, 2, 100, 50)),
            Err(Refused::Duplicate { .. })
        ));
        // A kill: no finish(), no Drop.
        std::mem::forget(store);
    }
    let mut store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 3, usize::MAX).unwrap();
    assert_eq!(store.chunks(), 5, "every accepted chunk is back");
    assert!(matches!(
        put(&mut store, &chunk(1, 4, 200, 50)),
        Err(Refused::Duplicate { .. })
    ));
    assert_eq!(put(&mut store, &chunk(1, 5, 250, 50)), Ok(()));
    drop(store);
    let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 3, usize::MAX).unwrap();
    assert_eq!(store.frames(), 300);
}

#[test]
fn a_truncated_file_keeps_its_whole_records() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
        for seq in 0..4 {
            put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
        }
        std::mem::forget(store);
    }
    let file = dir.path().join("data-000000.mcap");
    let len = std::fs::metadata(&file).unwrap().len();
    let f = std::fs::OpenOptions::new().write(true).open(&file).unwrap();
    f.set_len(len - 100).unwrap(); // cut into the last record
    let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
    assert_eq!(store.chunks(), 3);
    assert_eq!(store.recovery().partial_files, 1);
}

#[test]
fn foreign_channels_and_rates_are_refused_and_not_stored() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
    let named = TorqueChunk {
        channels: ChannelLayout::Named(vec!["joint_position_1".into()]),
        frames: vec![0.0; 50],
        ..chunk(1, 0, 0, 50)
    };
    assert!(matches!(
        put(&mut store, &named),
        Err(Refused::Channels(ChannelError::Missing { .. }))
    ));
    let slow = TorqueChunk {
        sample_rate_hz: 50.0,
        ..chunk(1, 1, 50, 50)
    };
    assert!(matches!(
        put(&mut store, &slow),
        Err(Refused::Rate {
            expected: Rate::Hz100,
            ..
        })
    ));
    assert_eq!(store.chunks(), 0);
    assert!(
        !dir.path().join("data-000000.mcap").exists(),
        "nothing was written"
    );
}

#[test]
fn the_trainer_keeps_the_inputs_it_trains_on_out_of_wider_chunks() {
    let with_kinematics = |seq: u64| TorqueChunk {
        channels: ChannelLayout::Set(InputSet::TorquesKinematics),
        frames: (0..50 * 24).map(|i| (i % 24) as f32).collect(),
        ..chunk(1, seq, seq * 50, 50)
    };
    let dir = tempfile::tempdir().unwrap();
    let conditioned = InputSet::TorquesKinematics.channels();
    {
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &conditioned, 100, usize::MAX).unwrap();
        assert!(
            matches!(
                put(&mut store, &chunk(1, 0, 0, 50)),
                Err(Refused::Channels(ChannelError::Missing { .. }))
            ),
            "torque-only frames cannot train a conditioned model"
        );
        assert_eq!(put(&mut store, &with_kinematics(1)), Ok(()));
        let cycles = store.cycles(50, 50);
        assert_eq!(
            (cycles[0].n_reconstructed(), cycles[0].n_context()),
            (12, 12)
        );
        assert_eq!(cycles[0].context(3)[0], 12.0);
    }
    // A torque-only trainer reads the same file: the torques of each frame, in order.
    let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
    let cycles = store.cycles(50, 50);
    assert_eq!(cycles[0].width(), 12);
    assert_eq!(cycles[0].frame(0)[11], 11.0);
}

#[test]
fn memory_keeps_the_newest_frames_while_the_disk_keeps_all() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, 200).unwrap();
        for seq in 0..10 {
            put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
        }
        assert_eq!((store.frames(), store.frames_in_memory()), (500, 200));
        // The newest 200 frames: 300..500.
        assert_eq!(
            store.cycles(200, 200)[0].frame(0)[0],
            (300 * N_CHANNELS) as f32
        );
    }
    let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, 200).unwrap();
    assert_eq!((store.frames(), store.frames_in_memory()), (500, 200));
}

#[test]
fn cycles_split_at_gaps_and_skip_alarmed_frames() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 100, usize::MAX).unwrap();
    for seq in 0..8 {
        put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
    }
    // A gap (frames 400..450 rejected at the agent), then 4 more chunks.
    for seq in 8..12 {
        put(&mut store, &chunk(1, seq, seq * 50 + 50, 50)).unwrap();
    }
    assert_eq!(
        store
            .cycles(150, 150)
            .iter()
            .map(Frames::len)
            .collect::<Vec<_>>(),
        vec![150, 150, 150]
    );
    let alarm = AlarmEvent {
        robot: RobotId::new("arm-01").unwrap(),
        state: AlarmState::Raised,
        window_start_ns: 0,
        window_end_ns: 1_490_000_000,
        score: 9.0,
        threshold: 3.0,
        channel_contributions: vec![1.0 / 12.0; 12],
        model_version: 1,
    };
    store
        .record_alarm(&alarm, &encode(&alarm).unwrap())
        .unwrap();
    let cleared = AlarmEvent {
        state: AlarmState::Cleared,
        ..alarm
    };
    store
        .record_alarm(&cleared, &encode(&cleared).unwrap())
        .unwrap();
    // Frames 0..=149 were under the alarm: the first run restarts at frame 150.
    let lens: Vec<usize> = store.cycles(150, 150).iter().map(Frames::len).collect();
    assert_eq!(lens, vec![150, 150]);
    // Drift checks see them all.
    assert_eq!(store.recent_cycles(150, 150).len(), 3);
}

fn open(dir: &Path) -> RobotStore {
    RobotStore::open(dir, Rate::Hz100, &torques(), 100, usize::MAX).unwrap()
}

#[test]
fn an_unreadable_file_is_quarantined_and_the_rest_is_served() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store = open(dir.path());
        for seq in 0..3 {
            put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
        }
    }
    std::fs::write(dir.path().join("data-000007.mcap"), b"not an mcap file").unwrap();
    let mut store = open(dir.path());
    assert_eq!(store.chunks(), 3);
    assert_eq!(store.recovery().quarantined_files, 1);
    assert!(dir
        .path()
        .join(QUARANTINE_DIR)
        .join("data-000007.mcap")
        .exists());
    assert!(!dir.path().join("data-000007.mcap").exists());
    assert_eq!(put(&mut store, &chunk(1, 3, 150, 50)), Ok(()));
    drop(store);
    let store = open(dir.path());
    assert_eq!(
        store.recovery(),
        Recovery::default(),
        "read once, never again"
    );
    assert_eq!(store.chunks(), 4);
}

#[test]
fn undecodable_records_are_read_once_and_the_good_ones_kept() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store = open(dir.path());
        put(&mut store, &chunk(1, 0, 0, 50)).unwrap();
        // What an older build could have stored: bytes this build refuses.
        store.append(false, 0, b"SN\x03\x01garbage").unwrap();
        put(&mut store, &chunk(1, 1, 50, 50)).unwrap();
    }
    let store = open(dir.path());
    let recovery = store.recovery();
    assert_eq!(
        (
            recovery.bad_records,
            recovery.salvaged_records,
            recovery.quarantined_files
        ),
        (1, 2, 1)
    );
    assert_eq!(store.chunks(), 2);
    drop(store);
    let store = open(dir.path());
    assert_eq!(store.recovery(), Recovery::default());
    assert_eq!(store.chunks(), 2, "the salvaged copies, stored once");
    assert_eq!(store.cycles(100, 100).len(), 1);
}

#[test]
fn a_failed_write_abandons_its_file_and_nothing_accepted_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = open(dir.path());
    put(&mut store, &chunk(1, 0, 0, 50)).unwrap();
    store.finish().unwrap();
    // The next file is a full disk: every write to it fails with ENOSPC.
    let full = dir.path().join("data-000001.mcap");
    std::os::unix::fs::symlink("/dev/full", &full).unwrap();
    let c1 = chunk(1, 1, 50, 50);
    assert!(store.insert(&c1, &encode(&c1).unwrap()).is_err());
    assert_eq!(store.write_failures(), 1);
    assert_eq!(
        store.chunks(),
        1,
        "a chunk that failed to write is not counted as stored"
    );
    assert!(
        !store.contains(1, 1),
        "and the resend of it is not a duplicate"
    );
    // Space again: the next record goes to a new file.
    assert_eq!(put(&mut store, &c1), Ok(()));
    put(&mut store, &chunk(1, 2, 100, 50)).unwrap();
    drop(store);
    std::fs::remove_file(&full).unwrap();
    let store = open(dir.path());
    assert_eq!(store.chunks(), 3);
    assert_eq!(store.cycles(150, 150).len(), 1, "frames 0..150 in one run");
}

#[test]
fn a_stream_at_the_counter_limit_does_not_overflow_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = open(dir.path());
    let max = sentinel_protocol::agent_to_trainer::MAX_COUNTER;
    let c = TorqueChunk {
        seq: max,
        first_frame: max,
        timestamp_ns: max,
        ..chunk(9, 0, 0, 50)
    };
    assert_eq!(put(&mut store, &c), Ok(()));
    assert_eq!(put(&mut store, &chunk(1, 0, 0, 50)), Ok(()));
    assert_eq!(store.cycles(50, 50).len(), 2);
    assert_eq!(store.recent_cycles(50, 50).len(), 2);
}

#[test]
fn retention_at_rotation_keeps_the_store_within_its_bound_plus_the_open_file() {
    let dir = tempfile::tempdir().unwrap();
    let file_bytes = {
        let mut probe =
            RobotStore::open(&dir.path().join("probe"), Rate::Hz100, &torques(), 2, 100).unwrap();
        for seq in 0..2 {
            put(&mut probe, &chunk(1, seq, seq * 50, 50)).unwrap();
        }
        probe.finish().unwrap();
        probe.bytes_on_disk().unwrap()
    };
    // Room for three finished files; memory holds two chunks (one file).
    let bound = 3 * file_bytes;
    let day = std::time::Duration::from_secs(86_400);
    let mut store = RobotStore::open(&dir.path().join("arm"), Rate::Hz100, &torques(), 2, 100)
        .unwrap()
        .with_retention(day, bound);
    for seq in 0..40 {
        put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
        let on_disk = store.bytes_on_disk().unwrap();
        assert!(
            on_disk <= bound + file_bytes,
            "after chunk {seq}: {on_disk} bytes, bound {bound} plus one file of {file_bytes}"
        );
    }
    // The periodic pass reports what the rotations deleted (files 0-15 of the 20 written) with
    // its own deletion: it counts the open file too, so one more finished file goes.
    let r = store
        .apply_retention(day, bound, std::time::SystemTime::now())
        .unwrap();
    assert_eq!(r.files_deleted, 17);
    assert_eq!(
        store
            .apply_retention(day, bound, std::time::SystemTime::now())
            .unwrap()
            .files_deleted,
        0
    );
}

#[test]
fn retention_deletes_old_and_oversized_files_but_never_what_training_reads() {
    let dir = tempfile::tempdir().unwrap();
    // Two chunks per file; memory holds the newest 200 frames (4 chunks, files 3 and 4).
    let mut store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 2, 200).unwrap();
    for seq in 0..10 {
        put(&mut store, &chunk(1, seq, seq * 50, 50)).unwrap();
    }
    store.finish().unwrap();
    let files = |d: &Path| {
        let mut n: Vec<u32> = std::fs::read_dir(d)
            .unwrap()
            .filter_map(|e| file_number(&e.unwrap().path()))
            .collect();
        n.sort();
        n
    };
    assert_eq!(files(dir.path()), [0, 1, 2, 3, 4]);
    let total = store.bytes_on_disk().unwrap();
    let now = std::time::SystemTime::now();
    let day = std::time::Duration::from_secs(86_400);
    // Within both limits: nothing goes.
    let kept = store.apply_retention(day, total, now).unwrap();
    assert_eq!((kept.files_deleted, kept.bytes_kept), (0, total));
    // Over the size limit: the oldest go first, until it fits.
    let oldest = std::fs::metadata(dir.path().join("data-000000.mcap"))
        .unwrap()
        .len();
    let r = store.apply_retention(day, total - oldest, now).unwrap();
    assert_eq!(r.files_deleted, 1);
    assert_eq!(files(dir.path()), [1, 2, 3, 4]);
    // Everything "too old" (a day later): still never the files holding memory's frames.
    let r = store.apply_retention(day, u64::MAX, now + 2 * day).unwrap();
    assert_eq!(r.files_deleted, 2);
    assert_eq!(files(dir.path()), [3, 4]);
    let r = store.apply_retention(day, 0, now + 2 * day).unwrap();
    assert_eq!(r.files_deleted, 0, "what training reads stays");
    assert_eq!(store.cycles(200, 200).len(), 1);
    drop(store);
    let store = RobotStore::open(dir.path(), Rate::Hz100, &torques(), 2, 200).unwrap();
    assert_eq!(store.frames(), 200);
}

#[test]
fn a_ros2_robot_s_chunks_train_a_joint_state_model_and_its_joints_survive_a_restart() {
    let joints: Vec<String> = [
        "shoulder_pan",
        "shoulder_lift",
        "elbow",
        "wrist_1",
        "wrist_2",
        "wrist_3",
    ]
    .map(String::from)
    .to_vec();
    let joint_state = |seq: u64| TorqueChunk {
        channels: ChannelLayout::Joints(joints.clone()),
        frames: (0..50 * 18).map(|i| (i % 18) as f32).collect(),
        ..chunk(1, seq, seq * 50, 50)
    };
    let dir = tempfile::tempdir().unwrap();
    let inputs = InputSet::JointState.channels();
    {
        let mut store =
            RobotStore::open(dir.path(), Rate::Hz100, &inputs, 100, usize::MAX).unwrap();
        assert!(store.joints().is_none());
        assert_eq!(put(&mut store, &joint_state(0)), Ok(()));
        let cycles = store.cycles(50, 50);
        assert_eq!(
            (cycles[0].n_reconstructed(), cycles[0].n_context()),
            (6, 12)
        );
        assert_eq!(store.joints(), Some(joints.as_slice()));
        std::mem::forget(store);
    }
    let store = RobotStore::open(dir.path(), Rate::Hz100, &inputs, 100, usize::MAX).unwrap();
    assert_eq!(
        store.joints(),
        Some(joints.as_slice()),
        "read back from the file"
    );
}
