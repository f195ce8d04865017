//! salsa's reader and decoders on recorded bags from other projects (`../shared/data/real/`,
//! see its README): counts and values from what the README says they hold.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use salsa::bag::Bag;
use salsa::msgs;

fn real(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/real").join(name)
}

/// embag's five Luminar clouds: fields x, y, z, intensity, time_sec, time_nsec, laser_id in a
/// 32-byte point. Decoded through their own field list, they give what reading x, y, z at
/// offsets 0, 4, 8 of each point gives (the layout the README states); the first has the
/// README's 35,707 points.
#[test]
fn pointcloud2_with_extra_fields_decodes_through_its_field_list() {
    let bag = Bag::open(&real("embag_test.bag")).unwrap();
    let conn = bag.connections.iter().find(|c| c.topic == "/luminar_pointcloud").expect("the cloud topic");
    assert_eq!(conn.msg_type, msgs::POINT_CLOUD2);
    let entries: Vec<_> = bag.index.iter().filter(|e| e.conn == conn.id).copied().collect();
    assert_eq!(entries.len(), 5);
    let mut counts = Vec::new();
    bag.read_messages(&entries, |_, _, data| {
        let cloud = msgs::decode_pointcloud2(data).unwrap();
        // The payload is the last field but one (`data`, then `is_dense`): its length sits
        // 4 + len + 1 bytes before the end.
        let n = cloud.points.len();
        let payload_len = n * 32;
        let payload = &data[data.len() - 1 - payload_len..data.len() - 1];
        let declared = u32::from_le_bytes(data[data.len() - 5 - payload_len..data.len() - 1 - payload_len].try_into().unwrap()) as usize;
        assert_eq!(declared, payload_len, "a dense 32-byte point layout");
        for (p, raw) in cloud.points.iter().zip(payload.chunks_exact(32)) {
            let f = |o: usize| f32::from_le_bytes(raw[o..o + 4].try_into().unwrap());
            assert_eq!(p.map(f32::to_bits), [f(0), f(4), f(8)].map(f32::to_bits));
        }
        counts.push(n);
        Ok(())
    })
    .unwrap();
    assert_eq!(counts.len(), 5);
    assert_eq!(counts[0], 35_707);
}

/// rosbag.js's unsorted-chunks bag: three `std_msgs/String` whose chunks are out of time
/// order come out in time order.
#[test]
fn unsorted_chunks_read_in_time_order() {
    let bag = Bag::open(&real("rosbagjs_example-unsorted-chunks.bag")).unwrap();
    assert_eq!(bag.chunks.len(), 3);
    assert!(bag.chunks.windows(2).any(|w| w[1].start_ns < w[0].start_ns), "the chunks are out of order");
    let mut times = Vec::new();
    let entries = bag.index.clone();
    bag.read_messages(&entries, |_, e, data| {
        let len = u32::from_le_bytes(data[..4].try_into().unwrap()) as usize;
        assert_eq!(data.len(), 4 + len, "a std_msgs/String");
        times.push(e.time_ns);
        Ok(())
    })
    .unwrap();
    assert_eq!(times.len(), 3);
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
}

/// rosbag.js's turtlesim recording: /tf in tf's old type over two connections, decoded by
/// the tf decoder; every transform names frames.
#[test]
fn old_tf_messages_over_two_connections_decode() {
    let bag = Bag::open(&real("rosbagjs_example.bag")).unwrap();
    let tf: Vec<_> = bag.connections.iter().filter(|c| c.topic == "/tf").collect();
    assert_eq!(tf.len(), 2);
    assert!(tf.iter().all(|c| c.msg_type == msgs::TF1_MESSAGE));
    let ids: Vec<u32> = tf.iter().map(|c| c.id).collect();
    let entries: Vec<_> = bag.index.iter().filter(|e| ids.contains(&e.conn)).copied().collect();
    let mut per_conn = std::collections::BTreeMap::<u32, usize>::new();
    bag.read_messages(&entries, |c, _, data| {
        let t = msgs::decode_tf(data).unwrap();
        assert!(!t.is_empty() && t.iter().all(|t| !t.parent.is_empty() && !t.child.is_empty()));
        *per_conn.entry(c.id).or_default() += 1;
        Ok(())
    })
    .unwrap();
    assert_eq!(per_conn.len(), 2, "messages on both connections");
}

/// The hash taken alongside the reads is the file's BLAKE3, whatever the chunks' order and
/// compression and however few of the messages are read: the same as hashing the file
/// front to back with the `blake3` crate, which `tests/test_dataset_format.py` checks against the
/// `blake3` package.
#[test]
fn hash_taken_while_reading_is_the_files_blake3() {
    for name in [
        "rosbagjs_example.bag",
        "rosbagjs_example-bz2.bag",
        "rosbagjs_example-lz4.bag",
        "rosbagjs_example-unsorted-chunks.bag",
        "embag_test.bag",
        "nebula_vlp16_velodynescan.bag",
    ] {
        let bag = Bag::open(&real(name)).unwrap();
        let whole = blake3::hash(&std::fs::read(real(name)).unwrap()).to_hex().to_string();
        let all = bag.index.clone();
        let first_conn = bag.index[0].conn;
        let one_topic: Vec<_> = bag.index.iter().filter(|e| e.conn == first_conn).copied().collect();
        let last_only = vec![*bag.index.last().unwrap()];
        for (what, entries) in [("every message", &all), ("one connection", &one_topic), ("the last message", &last_only), ("no message", &vec![])] {
            let mut seen = 0usize;
            let hash = bag
                .read_messages_and_hash(entries, |_, _, _| {
                    seen += 1;
                    Ok(())
                })
                .unwrap();
            assert_eq!(seen, entries.len(), "{name}, {what}");
            assert_eq!(hash, whole, "{name}, {what}");
        }
    }
}

/// A consumer that stops at the first message gets its own error back, with the hashing
/// thread and the readers stopped, not left waiting on each other.
#[test]
fn stopping_early_while_hashing_returns_the_consumers_error() {
    let bag = Bag::open(&real("embag_test.bag")).unwrap();
    assert!(bag.chunks.len() > 3, "several chunks in flight");
    let entries = bag.index.clone();
    let err = bag.read_messages_and_hash(&entries, |_, _, _| Err(salsa::error::SalsaError::Config("stop here".into()))).unwrap_err();
    assert!(err.to_string().contains("stop here"), "{err}");
}
