//! Property test of the bag parser: the golden bags, mutated at random (bytes flipped, runs
//! overwritten with large length values, truncated, bytes inserted), must give an error or a
//! result, never a panic, never a hang, and never an allocation far beyond the bag's size.
//! Bounded: a fixed number of cases, each on a bag of a few KB.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]
// A counting global allocator needs `unsafe impl GlobalAlloc`; it only forwards to System.
#![allow(unsafe_code)]

mod fuzzing;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use fuzzing::{apply, largest_allocation, mutation};
use proptest::prelude::*;
use salsa::bag::Bag;
use salsa::config::Config;
use salsa::label::Labeller;
use salsa::msgs;

#[global_allocator]
static ALLOC: fuzzing::Counting = fuzzing::Counting;

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/bags").join(name)).unwrap()
}

/// Opens and fully reads a bag: every message decoded by its type, then labelled.
fn exercise(path: &std::path::Path) {
    let Ok(bag) = Bag::open(path) else { return };
    let entries = bag.index.clone();
    let _ = bag.read_messages(&entries, |conn, _e, data| {
        let _ = match conn.msg_type.as_str() {
            msgs::ODOMETRY => msgs::decode_odometry(data).map(|_| ()),
            msgs::TF_MESSAGE => msgs::decode_tf(data).map(|_| ()),
            msgs::COMPRESSED_IMAGE => msgs::decode_compressed_image(data).map(|_| ()),
            msgs::POINT_CLOUD2 => msgs::decode_pointcloud2(data).map(|_| ()),
            msgs::VELODYNE_SCAN => msgs::decode_velodyne_scan(data).map(|_| ()),
            _ => Ok(()),
        };
        Ok(())
    });
    let config = Config::default();
    let _ = Labeller::new(&bag, &config.robot.spot, &config.label).run(|_| Ok(()));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, max_shrink_iters: 200, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_bags_never_panic_hang_or_balloon(
        which in 0usize..3,
        ms in proptest::collection::vec(mutation(), 1..6),
    ) {
        let name = ["none.bag", "bz2.bag", "lz4.bag"][which];
        let bytes = apply(fixture(name), &ms);
        let dir = std::env::temp_dir().join(format!("salsa-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, &bytes).unwrap();
        let start = Instant::now();
        let largest = largest_allocation(|| exercise(&path));
        let took = start.elapsed();
        // A few KB of bag: nothing should need more than a few MB at once, nor take long.
        prop_assert!(largest < 16 << 20, "largest allocation {largest} bytes for a {} byte bag ({ms:?})", bytes.len());
        prop_assert!(took < Duration::from_secs(5), "took {took:?} ({ms:?})");
    }
}

#[test]
fn untouched_fixtures_label_without_error() {
    // The mutations start from good bags: check they are good.
    for name in ["none.bag", "bz2.bag", "lz4.bag"] {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/bags");
        let bag = Bag::open(&dir.join(name)).unwrap();
        let config = Config::default();
        let summary = Labeller::new(&bag, &config.robot.spot, &config.label).run(|_| Ok(())).unwrap();
        // 4 images 60 ms apart make one frame at 3 Hz, and 0.22 s of odometry is shorter than
        // the 2.67 s horizon: it is dropped.
        assert_eq!(summary.frames, 0);
        assert_eq!(summary.skipped["image_between_frames"], 3, "{name}: {summary:?}");
        assert_eq!(summary.skipped["frame_horizon_past_last_odometry"], 1, "{name}: {summary:?}");
    }
}

/// Found by the property test: one flipped bit in the bag header's chunk count made the
/// reader reserve room for a million chunk infos.
#[test]
fn a_corrupt_count_in_the_bag_header_allocates_nothing_big() {
    let mut bytes = fixture("lz4.bag");
    bytes[84] ^= 11;
    let path = std::env::temp_dir().join(format!("salsa-fuzz-count-{}.bag", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    let largest = largest_allocation(|| exercise(&path));
    assert!(largest < 4 << 20, "largest allocation {largest} bytes");
}
