//! Property test of the dataset readers, as of the bag parser (fuzz_bag.rs): real dataset
//! files, written by salsa's own writers (`DatasetWriter`, `assemble`), and real encodings of
//! the serving bundles and the work protocol, mutated at random, must give an error or a
//! result when read, never a panic, a hang, or an allocation sized from a corrupt count.
//! Bounded: a fixed number of cases, each on files of a few KB.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]
// The counting global allocator needs `unsafe impl GlobalAlloc`; it only forwards to System.
#![allow(unsafe_code)]

mod fuzzing;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use dataset_schema::bundle::{FrameBundle, PairBundle};
use dataset_schema::pairs::{FramePeople, PairRecord};
use dataset_schema::patch::PatchRect;
use dataset_schema::work::{Boxes, Pair, WorkItem, WorkResult};
use dataset_schema::{BagRecord, CompressedImage, Dataset, DatasetMetadata, FrameRecord, Waypoint, FORMAT_VERSION};
use fuzzing::{apply, largest_allocation, mutation};
use proptest::prelude::*;
use salsa::build::assemble::assemble;
use salsa::build::items::Frames;
use salsa::build::journal::Journal;
use salsa::config::Config;
use salsa::dataset::DatasetWriter;
use salsa::geometry::PlanePoints;
use salsa::label::LabelledFrame;

#[global_allocator]
static ALLOC: fuzzing::Counting = fuzzing::Counting;

fn png(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::GrayImage::from_pixel(w, h, image::Luma([200])).write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

fn jpeg(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::from_pixel(w, h, image::Rgb([90, 120, 150])).write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Jpeg).unwrap();
    out
}

/// The bag's own camera, for its 16x12 images (the profile's model is 16:9).
fn camera_info() -> dataset_schema::metadata::CameraInfo {
    dataset_schema::metadata::CameraInfo {
        topic: "/camera/rgb/camera_info".into(),
        width: 16,
        height: 12,
        fx: 10.0,
        fy: 10.0,
        cx: 8.0,
        cy: 6.0,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
    }
}

/// A built dataset of two frames and a pair, written by salsa's writers: its folder, written
/// once per test process (the tests run on several threads).
fn real_dataset() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(write_real_dataset).clone()
}

fn write_real_dataset() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("salsa-fuzz-dataset-{}", std::process::id()));
    let config = Config::default();
    let mut writer = DatasetWriter::create(&dir).unwrap();
    let mut spool = writer.spool(config.label.obstacle_radius_m, config.label.obstacle_grid_m).unwrap();
    for index in 0..2u32 {
        let record = FrameRecord {
            bag: "a.bag".into(),
            index,
            camera_topic: "/camera/rgb/image_raw/compressed".into(),
            stamp_ns: 1_000_000_000 + index as i64,
            waypoints: std::array::from_fn(|i| Waypoint::new(0.4 * i as f64, 0.0, 0.0)),
            clearance: Some(1.5),
            ..Default::default()
        };
        let obstacles = Some(PlanePoints { xs: vec![1.0, 2.0], ys: vec![0.5, -0.5] });
        spool.push(&LabelledFrame { record, image_format: "jpeg".into(), image: jpeg(16, 12), obstacles }).unwrap();
    }
    writer.commit(spool).unwrap();
    let bag = BagRecord {
        name: "a.bag".into(),
        size: 1,
        blake3: "0".into(),
        robot: "jackal".into(),
        frames: 2,
        skipped: BTreeMap::new(),
        warnings: vec![],
        camera_info: Some(camera_info()),
    };
    let meta = DatasetMetadata {
        format_version: FORMAT_VERSION.into(),
        tool_version: salsa::TOOL_VERSION.into(),
        status: "complete".into(),
        config: serde_json::to_value(&config).unwrap(),
        bags: vec![bag],
        failed_bags: vec![],
    };
    writer.finish(&meta).unwrap();
    let frames = Frames::open(Dataset::open(&dir).unwrap(), &config).unwrap();
    let journal = Journal::open(&dir).unwrap();
    for (i, it) in frames.items.iter().enumerate() {
        let pairs = if i == 0 {
            vec![Pair {
                pair_id: "0123456789abcdef0123".into(),
                kind: "object".into(),
                verified: true,
                boxes: Boxes(vec![[1.0, 2.0, 8.0, 10.0]]),
                patch: PatchRect { x: 1, y: 2, width: 8, height: 9 },
                patch_png: png(8, 9),
                mask_png: png(8, 9),
                ..Default::default()
            }]
        } else {
            vec![]
        };
        let r = WorkResult {
            item_id: it.item_id(),
            status: if pairs.is_empty() { 1 } else { 0 },
            people: vec![],
            backends_json: "{}".into(),
            timings_json: "{}".into(),
            pairs,
            ..Default::default()
        };
        journal.put(&it.bag, it.index, 1, &r).unwrap();
    }
    assemble(&dir, &frames, &journal, &BTreeMap::new()).unwrap();
    dir
}

/// Opens a dataset and reads everything in it, as the verbs do.
fn read_everything(dir: &Path) {
    let Ok(ds) = Dataset::open(dir) else { return };
    let _ = ds.frames_in_time_order();
    for f in ds.frames() {
        let _ = ds.image(f).map(|(_, data)| CompressedImage::decode(data).is_ok());
        let _ = ds.obstacles(f);
        let _ = ds.people(f);
        let _ = FrameRecord::decode(ds.frame_record_bytes(f));
    }
    for p in ds.pairs() {
        // As export, fetch and the report do: the edited scene rebuilt from the patch.
        if let (Ok((_, jpeg)), Ok((patch, mask))) = (ds.image(ds.frame_of(p)), ds.pair_images(p)) {
            if let Ok(original) = salsa::export::Original::decode(jpeg, "original") {
                let _ = salsa::export::rebuild_pair(&original.pixels, p.record.pair.patch, patch, mask, "pair");
            }
        }
        let _ = PairRecord::decode(ds.pair_record_bytes(p));
        let _ = ds.frame_of(p);
    }
}

fn check(bytes_len: usize, took: Duration, largest: usize, what: &str) -> Result<(), TestCaseError> {
    prop_assert!(largest < 16 << 20, "largest allocation {largest} bytes reading {bytes_len} bytes of {what}");
    prop_assert!(took < Duration::from_secs(5), "took {took:?} on {what}");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1500, max_shrink_iters: 200, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_dataset_files_never_panic_hang_or_balloon(which in 0usize..2, ms in proptest::collection::vec(mutation(), 1..6)) {
        let good = real_dataset();
        let dir = std::env::temp_dir().join(format!("salsa-fuzz-mutated-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (name, other) = [("frames.mcap", "pairs.mcap"), ("pairs.mcap", "frames.mcap")][which];
        let bytes = apply(std::fs::read(good.join(name)).unwrap(), &ms);
        std::fs::write(dir.join(name), &bytes).unwrap();
        std::fs::copy(good.join(other), dir.join(other)).unwrap();
        let start = Instant::now();
        let largest = largest_allocation(|| read_everything(&dir));
        check(bytes.len(), start.elapsed(), largest, name)?;
    }

    #[test]
    fn mutated_bundles_and_work_messages_never_panic_or_balloon(which in 0usize..4, ms in proptest::collection::vec(mutation(), 1..6)) {
        let img = jpeg(16, 12);
        let frame = FrameRecord { bag: "a.bag".into(), index: 3, ..Default::default() }.encode();
        let pair = PairRecord { bag: "a.bag".into(), frame_index: 3, ..Default::default() }.encode();
        let people = FramePeople { bag: "a.bag".into(), ..Default::default() }.encode();
        let result = WorkResult { item_id: "a.bag/3".into(), pairs: vec![Pair { pair_id: "x".into(), boxes: Boxes(vec![[0.0; 4]]), patch_png: png(4, 4), ..Default::default() }], ..Default::default() };
        let item = WorkItem {
            item_id: "a.bag/3".into(),
            bag: "a.bag".into(),
            frame_index: 3,
            stamp_ns: 1,
            dataset_seed: 0,
            waypoints: [Waypoint::default(); 8],
            camera: dataset_schema::work::CameraModel { width: 16, height: 12, fx: 8.0, fy: 8.0, cx: 8.0, cy: 6.0, mount_xyz: [0.0; 3], mount_rpy: [0.0; 3], base_height_m: 0.1, intrinsics_source: "profile".into(), mount_source: "profile".into() },
            image_format: "jpeg".into(),
            image: img.clone(),
            options_json: "{}".into(),
            obstacles_x: vec![1.0, 2.0],
            obstacles_y: vec![-1.0, 0.5],
            nearby: vec![dataset_schema::work::NearbyImage { stamp_ns: 2, image_format: "jpeg".into(), image: img.clone() }],
        };
        let good = match which {
            0 => PairBundle { pair: pair.clone(), frame: frame.clone(), original_format: "jpeg".into(), original: img.clone(), patch_png: Vec::new(), mask_png: Vec::new() }.encode(),
            1 => FrameBundle { frame: frame.clone(), image_format: "jpeg".into(), image: img.clone(), obstacles: Vec::new(), people: people.clone() }.encode(),
            2 => result.encode(),
            _ => item.encode(),
        };
        let bytes = apply(good, &ms);
        let start = Instant::now();
        let largest = largest_allocation(|| {
            match which {
                0 => if let Ok(b) = PairBundle::decode(&bytes) { let _ = (PairRecord::decode(&b.pair), FrameRecord::decode(&b.frame)); },
                1 => if let Ok(b) = FrameBundle::decode(&bytes) { let _ = (FrameRecord::decode(&b.frame), FramePeople::decode(&b.people)); },
                2 => { let _ = WorkResult::decode(&bytes); }
                _ => { let _ = WorkItem::decode(&bytes); }
            }
        });
        check(bytes.len(), start.elapsed(), largest, ["a pair bundle", "a frame bundle", "a work result", "a work item"][which])?;
    }
}

#[test]
fn the_unmutated_dataset_reads_whole() {
    let ds = Dataset::open(&real_dataset()).unwrap();
    assert_eq!((ds.index().frames.len(), ds.pairs().len()), (2, 1));
    let p = &ds.pairs()[0];
    let (patch, mask) = ds.pair_images(p).unwrap();
    assert_eq!((patch, mask), (png(8, 9).as_slice(), png(8, 9).as_slice()));
    assert_eq!(p.record.pair.patch, PatchRect { x: 1, y: 2, width: 8, height: 9 });
    assert!(ds.obstacles(ds.frame_of(p)).unwrap().is_some() && ds.people(ds.frame_of(p)).unwrap().is_some());
}

/// Found by the property test: one flipped byte in the length of `salsa.build`'s key-value map
/// made the mcap crate's reader allocate 4 GiB for a 6 KB file (and its summary reader
/// likewise from other lengths); the records are now parsed by dataset_schema::index.
#[test]
fn a_corrupt_metadata_map_length_allocates_nothing_big() {
    let good = real_dataset();
    let mut bytes = std::fs::read(good.join("pairs.mcap")).unwrap();
    let s = dataset_schema::index::summary(&bytes, Path::new("pairs.mcap")).unwrap();
    let at = s.metadata_indexes["salsa.build"] as usize;
    let name_len = u32::from_le_bytes(bytes[at + 9..at + 13].try_into().unwrap()) as usize;
    let map_len_at = at + 13 + name_len;
    bytes[map_len_at..map_len_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let dir = std::env::temp_dir().join(format!("salsa-fuzz-metadata-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("pairs.mcap"), &bytes).unwrap();
    std::fs::copy(good.join("frames.mcap"), dir.join("frames.mcap")).unwrap();
    let largest = largest_allocation(|| {
        let e = Dataset::open(&dir).err().expect("a corrupt metadata record is an error").to_string();
        assert!(e.contains("pairs.mcap") && e.contains("salsa.build"), "{e}");
    });
    assert!(largest < 1 << 20, "largest allocation {largest} bytes");
}

/// Issue 22: a flipped byte in any chunk of either file, or in the summary, is an error that
/// names the file and the damaged record's byte, from `Dataset::open` (the one reader every
/// verb, the server and the Python reader go through). The chunks are found by the mcap
/// crate's own summary reader, not ours.
#[test]
fn a_flipped_byte_in_any_chunk_or_the_summary_is_a_located_crc_error() {
    let good = real_dataset();
    let dir = std::env::temp_dir().join(format!("salsa-crc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut checked = 0;
    for file in ["frames.mcap", "pairs.mcap"] {
        let bytes = std::fs::read(good.join(file)).unwrap();
        let summary = mcap::read::Summary::read(&bytes).unwrap().expect("salsa's files have a summary");
        assert!(!summary.chunk_indexes.is_empty());
        let mut places: Vec<(usize, usize, &str)> = summary
            .chunk_indexes
            .iter()
            // The middle of the chunk's records (well past its header).
            .map(|c| (c.chunk_start_offset as usize, (c.chunk_start_offset + c.chunk_length / 2 + 30) as usize, "chunk"))
            .collect();
        let footer_at = bytes.len() - 8 - 9 - 20;
        let summary_start = u64::from_le_bytes(bytes[footer_at + 9..footer_at + 17].try_into().unwrap()) as usize;
        places.push((summary_start, summary_start + 12, "summary section"));
        for (record_at, flip_at, what) in places {
            for other in ["frames.mcap", "pairs.mcap"] {
                std::fs::copy(good.join(other), dir.join(other)).unwrap();
            }
            let mut damaged = bytes.clone();
            damaged[flip_at] ^= 0x10;
            std::fs::write(dir.join(file), &damaged).unwrap();
            let e = Dataset::open(&dir).err().unwrap_or_else(|| panic!("{file}: a flipped byte at {flip_at} went unnoticed"));
            let text = e.to_string();
            assert!(matches!(e, dataset_schema::SchemaError::BadChecksum { .. }), "{file} {what}: {text}");
            assert!(text.contains(file) && text.contains(&format!("byte {record_at}:")) && text.contains(what), "{text}");
            checked += 1;
        }
    }
    assert!(checked >= 4);
}
