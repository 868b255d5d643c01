//! The reader against real MCAP files written by others (see
//! shared/data/README.md: crates-io mcap 0.26.0 fixtures, MIT, Foxglove;
//! rosbag2 test bags, Apache-2.0, ros2/rosbag2 commit 25304dd3).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use hybrot_recording::{count_messages, read_recording, read_recording_strict, RecordingError};

/// `../shared/data/mcap/<sub>`; the tests that read it are `#[ignore]`d for it
/// (run with `--include-ignored`, a missing folder fails them).
fn data_dir(sub: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/mcap")
        .join(sub);
    assert!(
        dir.is_dir(),
        "needs {} (../shared/data beside the checkout)",
        dir.display()
    );
    dir
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn crates_io_fixtures() {
    let dir = data_dir("crates-io-mcap-0.26.0");
    for name in ["compressed.mcap", "uncompressed.mcap"] {
        let path = dir.join(name);
        let (n, topics, damage) = count_messages(&path, true).expect(name);
        assert_eq!(n, 826, "{name}");
        assert_eq!(topics.values().sum::<u64>(), 826);
        assert_eq!(damage, None, "{name}");
        assert_eq!(count_messages(&path, false).expect(name).0, 826);
    }

    // No summary section, but DataEnd + Footer + magic: complete, not damaged.
    let path = dir.join("zstd_chunk_with_padding.mcap");
    let (n, _, damage) = count_messages(&path, true).expect("padding");
    assert_eq!((n, damage), (12, None));

    // The only chunk was never closed (placeholder lengths): strict fails,
    // tolerant describes it and returns nothing.
    let path = dir.join("chunk_not_closed.mcap");
    let err = count_messages(&path, true).expect_err("strict must fail");
    assert!(matches!(err, RecordingError::Damaged { .. }), "{err}");
    let (n, _, damage) = count_messages(&path, false).expect("tolerant");
    assert_eq!(n, 0);
    let damage = damage.expect("damage described");
    assert!(damage.contains("never closed"), "{damage}");
    let rec = read_recording(&path).expect("tolerant read");
    assert!(rec.damage.is_some() && rec.topics.is_empty());
    assert!(read_recording_strict(&path).is_err());
}

#[test]
#[ignore = "needs ../shared/data (beside the checkout): cargo test -- --include-ignored"]
fn rosbag2_fixtures_read() {
    let dir = data_dir("rosbag2");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("list rosbag2")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    assert!(!files.is_empty());
    for path in files {
        let (n, topics, damage) =
            count_messages(&path, true).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        println!("{}: {n} messages, topics {topics:?}", path.display());
        assert_eq!(damage, None);
        assert_eq!(topics.values().sum::<u64>(), n);
        // cdr topics are unknown to the Hybrot reader: counted, ignored.
        let rec = read_recording_strict(&path).expect("unknown topics are ignored");
        assert_eq!(rec.topics, topics);
        assert!(rec.events.is_empty());
    }
}

#[test]
fn not_mcap_is_an_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("x.mcap");
    std::fs::write(&path, b"hello, this is not an mcap file").expect("write");
    assert!(matches!(
        read_recording(&path),
        Err(RecordingError::NotMcap { .. })
    ));
    std::fs::write(&path, b"\x89MC").expect("write");
    assert!(matches!(
        count_messages(&path, false),
        Err(RecordingError::NotMcap { .. })
    ));
    assert!(matches!(
        read_recording(&dir.path().join("missing.mcap")),
        Err(RecordingError::Io { .. })
    ));
}
