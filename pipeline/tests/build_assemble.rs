//! The dataset writer, the build journal and `pairs.mcap`'s assembly, on real files: what
//! they write is read back by the mcap crate's own readers as well as by ours, and what a
//! failure leaves behind never looks like a finished file.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{dataset, frame, fresh_dir, metadata, BAG};
use dataset_schema::pairs::{DroppedPair, PairRecord, BUILD_METADATA_NAME, TOPIC_PAIRS, TOPIC_PAIR_MASK, TOPIC_PAIR_PATCH, TOPIC_PEOPLE};
use dataset_schema::patch::PatchRect;
use dataset_schema::work::{Pair, Person, Verdict, WorkResult, STATUS_ERROR, STATUS_NO_PEOPLE, STATUS_PAIRS};
use dataset_schema::{Dataset, TOPIC_CAMERA, TOPIC_FRAMES};
use salsa::build::assemble::assemble;
use salsa::build::items::Frames;
use salsa::build::journal::Journal;
use salsa::config::Config;
use salsa::dataset::DatasetWriter;

/// Messages per topic, as the mcap crate reads the file.
fn topics(path: &Path) -> BTreeMap<String, usize> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        *out.entry(m.unwrap().channel.topic.clone()).or_default() += 1;
    }
    out
}

/// The named metadata record, as the mcap crate's linear reader finds it.
fn metadata_record(path: &Path, name: &str) -> BTreeMap<String, String> {
    let bytes = std::fs::read(path).unwrap();
    let found: Vec<_> = mcap::read::LinearReader::new(&bytes)
        .unwrap()
        .filter_map(|r| match r.unwrap() {
            mcap::records::Record::Metadata(m) if m.name == name => Some(m.metadata),
            _ => None,
        })
        .collect();
    assert_eq!(found.len(), 1, "one {name} record");
    found.into_iter().next().unwrap()
}

fn png(w: u32, h: u32, value: u8) -> Vec<u8> {
    let mut out = Vec::new();
    image::GrayImage::from_pixel(w, h, image::Luma([value])).write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

fn pair(variant: &str, verified: bool, drop_reason: &str) -> Pair {
    let (patch_png, mask_png) = if verified { (png(8, 6, 40), png(8, 6, 255)) } else { (vec![], vec![]) };
    Pair {
        pair_id: format!("{BAG}-{variant}"),
        variant: variant.into(),
        kind: "object".into(),
        category: "traffic_cone".into(),
        boxes: dataset_schema::work::Boxes(vec![[4.0, 5.0, 12.0, 11.0]]),
        path_distance: vec![0.5],
        verified,
        drop_reason: drop_reason.into(),
        patch: PatchRect { x: 4, y: 5, width: 8, height: 6 },
        patch_png,
        mask_png,
        ..Default::default()
    }
}

fn result(index: u32, status: u8, reason: &str, pairs: Vec<Pair>) -> WorkResult {
    WorkResult {
        item_id: format!("{BAG}/{index}"),
        worker_id: "w1".into(),
        status,
        reason: reason.into(),
        people: vec![],
        backends_json: "{}".into(),
        timings_json: "{}".into(),
        pairs,
    }
}

#[test]
fn a_bag_joins_the_dataset_only_when_committed_and_the_file_only_when_finished() {
    let dir = fresh_dir("writer");
    std::fs::create_dir_all(&dir).unwrap();
    // A spool a killed run left behind holds nothing committed; other files are not ours.
    std::fs::write(dir.join(".spool-7"), b"half a bag").unwrap();
    std::fs::write(dir.join("notes.txt"), b"mine").unwrap();
    let config = Config::default();
    let mut writer = DatasetWriter::create(&dir).unwrap();
    assert!(!dir.join(".spool-7").exists() && dir.join("notes.txt").exists());
    let (r, g) = (config.label.obstacle_radius_m, config.label.obstacle_grid_m);
    let mut good = writer.spool(r, g).unwrap();
    let mut failed = writer.spool(r, g).unwrap();
    for index in 0..3 {
        good.push(&frame(index, (64, 36))).unwrap();
        failed.push(&frame(10 + index, (64, 36))).unwrap();
    }
    writer.discard(failed);
    writer.commit(good).unwrap();
    // Until the metadata is in, there is no frames.mcap, only its partial.
    assert!(!dir.join("frames.mcap").exists() && dir.join("frames.mcap.partial").exists());
    let done = writer.finish(&metadata(3, None)).unwrap();
    assert_eq!(done, dir.join("frames.mcap"));
    assert!(!dir.join("frames.mcap.partial").exists());
    let left: Vec<String> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(left.iter().all(|n| !n.starts_with(".spool-")), "{left:?}");
    // The mcap crate reads what the committed bag holds, and nothing of the discarded one.
    let t = topics(&done);
    assert_eq!((t[TOPIC_CAMERA], t[TOPIC_FRAMES]), (3, 3), "{t:?}");
    let ds = Dataset::open(&dir).unwrap();
    let indexes: Vec<u32> = ds.frames().map(|f| f.record.index).collect();
    assert_eq!(indexes, [0, 1, 2]);
    let (_, jpeg) = ds.image(ds.frames().next().unwrap()).unwrap();
    assert_eq!(image::load_from_memory(jpeg).unwrap().width(), 64);
}

#[test]
fn the_journal_keeps_the_first_result_and_locates_a_damaged_one() {
    let dir = fresh_dir("journal");
    let journal = Journal::open(&dir).unwrap();
    let first = result(3, STATUS_NO_PEOPLE, "no people", vec![]);
    assert!(journal.put(BAG, 3, 2, &first).unwrap());
    // A duplicate (a retried item answered twice) changes nothing.
    assert!(!journal.put(BAG, 3, 5, &result(3, STATUS_ERROR, "late", vec![])).unwrap());
    let e = journal.get(BAG, 3).unwrap().unwrap();
    assert_eq!((e.result, e.attempts), (first, 2));
    assert!(journal.get(BAG, 4).unwrap().is_none());
    assert_eq!(journal.done().unwrap().keys().cloned().collect::<Vec<_>>(), [(BAG.to_owned(), 3)]);
    let path = journal.done().unwrap()[&(BAG.to_owned(), 3)].clone();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
    let err = journal.get(BAG, 3).expect_err("a cut entry is an error").to_string();
    assert!(err.contains(&path.display().to_string()), "{err}");
    // Reading it failed; the entry is still there for a reader that can.
    assert!(path.exists() && journal.has(BAG, 3));
}

#[test]
fn pairs_are_assembled_from_the_journal_and_counted_once() {
    let dir = dataset("assemble", 3, (64, 36), None);
    let frames = Frames::open(Dataset::open(&dir).unwrap(), &Config::default()).unwrap();
    let journal = Journal::open(&dir).unwrap();
    let walker = Person {
        r#box: [4.0, 5.0, 12.0, 11.0],
        score: 0.8,
        relevant: true,
        ground: Some([6.0, 0.2]),
        judged: vec![Verdict { variant: "object/1".into(), judge: "hog".into(), role: "judge".into(), person: true, score: 0.7 }],
        ..Default::default()
    };
    let with_walker =
        WorkResult { people: vec![walker.clone()], ..result(0, STATUS_PAIRS, "", vec![pair("object/0", true, ""), pair("object/1", false, "person_remains")]) };
    journal.put(BAG, 0, 1, &with_walker).unwrap();
    journal.put(BAG, 1, 3, &result(1, STATUS_NO_PEOPLE, "no people", vec![])).unwrap();
    journal.put(BAG, 2, 1, &result(2, STATUS_ERROR, "decoder failed", vec![])).unwrap();
    let meta = BTreeMap::from([("seed".to_owned(), "7".to_owned())]);
    let (path, counts) = assemble(&dir, &frames, &journal, &meta).unwrap();
    assert_eq!(path, dir.join("pairs.mcap"));
    assert!(!dir.join("pairs.mcap.partial").exists());

    let c = &counts[BAG];
    assert_eq!((c.funnel.frames, c.funnel.relevant_frames, c.funnel.failed_frames), (3, 1, 1));
    assert_eq!((c.funnel.pairs_generated, c.funnel.pairs_verified), (2, 1));
    assert_eq!(c.dropped, BTreeMap::from([("person_remains".to_owned(), 1)]));
    assert_eq!(c.no_pair_reasons, BTreeMap::from([("error".to_owned(), 1), ("no people".to_owned(), 1)]));
    assert_eq!(c.retries, 2);

    // Only the verified pair is stored, with its patch and mask; every frame has its people.
    let t = topics(&path);
    assert_eq!((t[TOPIC_PAIRS], t[TOPIC_PAIR_PATCH], t[TOPIC_PAIR_MASK], t[TOPIC_PEOPLE]), (1, 1, 1, 3), "{t:?}");
    let build = metadata_record(&path, BUILD_METADATA_NAME);
    // A frame failed, so the file says it is partial, whatever else went well.
    assert_eq!((build["status"].as_str(), build["seed"].as_str(), build["format_version"].as_str()), ("partial", "7", dataset_schema::FORMAT_VERSION));
    let stored: BTreeMap<String, salsa::build::assemble::BuildCounts> = serde_json::from_str(&build["counts"]).unwrap();
    assert_eq!(stored, counts);

    let ds = Dataset::open(&dir).unwrap();
    assert!(ds.is_built());
    let pairs = ds.pairs();
    assert_eq!(pairs.len(), 1);
    // The images travel on their own channels, not in the record.
    let made = pair("object/0", true, "");
    let bare = Pair { patch_png: vec![], mask_png: vec![], ..made.clone() };
    let want = PairRecord { bag: BAG.into(), frame_index: 0, stamp_ns: 1_000_000_000, backends_json: "{}".into(), worker_id: "w1".into(), pair: bare };
    assert_eq!(pairs[0].record, want);
    assert_eq!(ds.pair_images(&pairs[0]).unwrap(), (made.patch_png.as_slice(), made.mask_png.as_slice()));
    let people = ds.people(ds.frames().nth(2).unwrap()).unwrap().unwrap();
    assert_eq!((people.status, people.reason.as_str(), people.attempts), (STATUS_ERROR, "decoder failed", 1));
    let dropped = ds.people(ds.frames().next().unwrap()).unwrap().unwrap();
    let one = DroppedPair { pair_id: format!("{BAG}-object/1"), variant: "object/1".into(), reason: "person_remains".into() };
    assert_eq!(dropped.dropped, [one]);
    // The worker's people, typed, as it sent them.
    assert_eq!(dropped.people, [walker]);
}

#[test]
fn a_frame_missing_from_the_journal_is_a_located_error_and_no_pairs_file() {
    let dir = dataset("assemble-missing", 2, (64, 36), None);
    let frames = Frames::open(Dataset::open(&dir).unwrap(), &Config::default()).unwrap();
    let journal = Journal::open(&dir).unwrap();
    journal.put(BAG, 0, 1, &result(0, STATUS_NO_PEOPLE, "no people", vec![])).unwrap();
    let err = assemble(&dir, &frames, &journal, &BTreeMap::new()).expect_err("a frame without a result").to_string();
    assert!(err.contains(&format!("{BAG}/1")), "{err}");
    assert!(!dir.join("pairs.mcap").exists());
    // The journal is as it was.
    assert!(journal.has(BAG, 0));
}
