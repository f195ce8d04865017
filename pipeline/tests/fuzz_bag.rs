//! Property test of the bag parser: the golden bags, mutated at random (bytes flipped, runs
//! overwritten with large length values, truncated, bytes inserted), must give an error or a
//! result, never a panic, never a hang, and never an allocation far beyond the bag's size.
//! Bounded: a fixed number of cases, each on a bag of a few KB.

// A counting global allocator needs `unsafe impl GlobalAlloc`; it only forwards to System.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use salsa::bag::Bag;
use salsa::config::Config;
use salsa::label::Labeller;
use salsa::msgs;

struct Counting;

static LARGEST: AtomicUsize = AtomicUsize::new(0);
/// The tests that measure LARGEST run one at a time (cargo runs tests on parallel threads).
static MEASURING: std::sync::Mutex<()> = std::sync::Mutex::new(());

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        LARGEST.fetch_max(l.size(), Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        LARGEST.fetch_max(n, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/bags").join(name)).unwrap()
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip { at: usize, mask: u8 },
    BigU32 { at: usize, value: u32 },
    Truncate { at: usize },
    Insert { at: usize, bytes: Vec<u8> },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(at, mask)| Mutation::Flip { at, mask }),
        (any::<usize>(), prop_oneof![Just(u32::MAX), Just(0x7fff_ffff), Just(0), 1u32..100_000]).prop_map(|(at, value)| Mutation::BigU32 { at, value }),
        any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
    ]
}

fn apply(mut b: Vec<u8>, ms: &[Mutation]) -> Vec<u8> {
    for m in ms {
        if b.is_empty() {
            break;
        }
        match m {
            Mutation::Flip { at, mask } => {
                let i = at % b.len();
                b[i] ^= mask;
            }
            Mutation::BigU32 { at, value } => {
                let i = at % b.len();
                for (k, byte) in value.to_le_bytes().iter().enumerate() {
                    if i + k < b.len() {
                        b[i + k] = *byte;
                    }
                }
            }
            Mutation::Truncate { at } => b.truncate(at % b.len()),
            Mutation::Insert { at, bytes } => {
                let i = at % b.len();
                b.splice(i..i, bytes.iter().copied());
            }
        }
    }
    b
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
        let _serial = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
        LARGEST.store(0, Ordering::Relaxed);
        let start = Instant::now();
        exercise(&path);
        let took = start.elapsed();
        let largest = LARGEST.load(Ordering::Relaxed);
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
    let _serial = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    LARGEST.store(0, Ordering::Relaxed);
    exercise(&path);
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(largest < 4 << 20, "largest allocation {largest} bytes");
}
