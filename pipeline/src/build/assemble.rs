//! `pairs.mcap` from the journal: frames in (bag, index) order, each frame's pairs in the
//! order the worker made them; written to `pairs.mcap.partial`, renamed when whole. Format
//! 2.0 stores each edit as a patch; a 1.1 build (`[build] pair_format`), whose workers
//! returned whole frames, stores the 1.x layout.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use dataset_schema::image::{IMAGE_SCHEMA, IMAGE_SCHEMA_NAME};
use dataset_schema::pairs::*;
use dataset_schema::people::{people_schema, PeopleLayout};
use dataset_schema::work::{Funnel, STATUS_ERROR, STATUS_PAIRS};
use dataset_schema::CompressedImage;

use super::items::Frames;
use super::journal::Journal;
use crate::error::{SalsaError, SalsaResult};

pub use dataset_schema::dataset::PAIRS_FILE;

/// Counts of a build, per bag and in total, for the summary and the metadata.
#[derive(Debug, Default, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct BuildCounts {
    #[serde(flatten)]
    pub funnel: Funnel,
    pub pairs_by_kind: BTreeMap<String, u64>,
    pub dropped: BTreeMap<String, u64>,
    pub no_pair_reasons: BTreeMap<String, u64>,
    pub retries: u64,
}

fn err(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

pub fn assemble(
    dataset: &Path,
    frames: &Frames,
    journal: &Journal,
    build_meta: &BTreeMap<String, String>,
) -> SalsaResult<(PathBuf, BTreeMap<String, BuildCounts>)> {
    let partial = dataset.join(format!("{PAIRS_FILE}.partial"));
    let file = File::create(&partial).map_err(|e| err(&partial, e))?;
    let mc = |e: mcap::McapError| err(&partial, e);
    let mut w =
        mcap::WriteOptions::new().profile("ros1").library(crate::TOOL_VERSION).compression(None).create(BufWriter::with_capacity(1 << 20, file)).map_err(mc)?;
    let v1 = frames.whole_frame_patches;
    let (version, pair_schema_text, edited_topic) =
        if v1 { ("1.1", pair_schema_1x(), TOPIC_PAIR_EDITED) } else { (dataset_schema::FORMAT_VERSION, pair_schema(), TOPIC_PAIR_PATCH) };
    let pair_schema = w.add_schema(PAIR_SCHEMA_NAME, "ros1msg", pair_schema_text.as_bytes()).map_err(mc)?;
    let people_layout = PeopleLayout::of_version(Some(version));
    let people_schema = w.add_schema(PEOPLE_SCHEMA_NAME, "ros1msg", people_schema(people_layout).as_bytes()).map_err(mc)?;
    let image_schema = w.add_schema(IMAGE_SCHEMA_NAME, "ros1msg", IMAGE_SCHEMA.as_bytes()).map_err(mc)?;
    let none = BTreeMap::new();
    let ch_pairs = w.add_channel(pair_schema, TOPIC_PAIRS, "ros1", &none).map_err(mc)?;
    let ch_edited = w.add_channel(image_schema, edited_topic, "ros1", &none).map_err(mc)?;
    let ch_mask = w.add_channel(image_schema, TOPIC_PAIR_MASK, "ros1", &none).map_err(mc)?;
    let ch_people = w.add_channel(people_schema, TOPIC_PEOPLE, "ros1", &none).map_err(mc)?;

    let mut counts: BTreeMap<String, BuildCounts> = BTreeMap::new();
    let mut pair_seq = 0u32;
    for (frame_seq, it) in frames.items.iter().enumerate() {
        let entry = journal.get(&it.bag, it.index)?.ok_or_else(|| err(&partial, format!("no result for {}", it.item_id())))?;
        let r = entry.result;
        let c = counts.entry(it.bag.clone()).or_default();
        c.funnel.frames += 1;
        c.retries += entry.attempts.saturating_sub(1) as u64;
        if r.status != STATUS_PAIRS {
            let reason = if r.status == STATUS_ERROR { "error".to_owned() } else { r.reason.clone() };
            *c.no_pair_reasons.entry(reason).or_default() += 1;
        }
        let t = it.stamp_ns.max(0) as u64;
        let mut dropped = Vec::new();
        let mut verified = 0u32;
        for p in &r.pairs {
            if !p.verified {
                *c.dropped.entry(p.drop_reason.clone()).or_default() += 1;
                dropped.push(DroppedPair { pair_id: p.pair_id.clone(), variant: p.variant.clone(), reason: p.drop_reason.clone() });
                continue;
            }
            verified += 1;
            *c.pairs_by_kind.entry(p.kind.clone()).or_default() += 1;
            let rec = PairRecord {
                bag: it.bag.clone(),
                frame_index: it.index,
                stamp_ns: it.stamp_ns,
                backends_json: r.backends_json.clone(),
                worker_id: r.worker_id.clone(),
                pair: p.clone(),
            };
            let header = |channel_id| mcap::records::MessageHeader { channel_id, sequence: pair_seq, log_time: t, publish_time: t };
            w.write_to_known_channel(&header(ch_pairs), &if v1 { rec.encode_1x() } else { rec.encode() }).map_err(mc)?;
            for (ch, png) in [(ch_edited, &p.patch_png), (ch_mask, &p.mask_png)] {
                let img = CompressedImage { seq: pair_seq, stamp_ns: it.stamp_ns, frame_id: &p.pair_id, format: "png", data: png }.encode();
                w.write_to_known_channel(&header(ch), &img).map_err(mc)?;
            }
            pair_seq += 1;
        }
        c.funnel.add_result(r.status, r.pairs.len() as u64, u64::from(verified));
        let people = FramePeople {
            bag: it.bag.clone(),
            frame_index: it.index,
            stamp_ns: it.stamp_ns,
            status: r.status,
            reason: r.reason.clone(),
            people: r.people.clone(),
            pairs_made: r.pairs.len() as u32,
            pairs_verified: verified,
            dropped,
            worker_id: r.worker_id.clone(),
            attempts: entry.attempts,
        };
        let header = mcap::records::MessageHeader { channel_id: ch_people, sequence: frame_seq as u32, log_time: t, publish_time: t };
        w.write_to_known_channel(&header, &people.encode_layout(people_layout)).map_err(mc)?;
    }
    let mut meta = build_meta.clone();
    meta.insert("format_version".into(), version.into());
    meta.insert("counts".into(), serde_json::to_string(&counts).expect("serializable"));
    let failed: u64 = counts.values().map(|c| c.funnel.failed_frames).sum();
    meta.insert("status".into(), if failed == 0 { "complete" } else { "partial" }.into());
    w.write_metadata(&mcap::records::Metadata { name: BUILD_METADATA_NAME.into(), metadata: meta }).map_err(mc)?;
    w.finish().map_err(mc)?;
    let file = w.into_inner().into_inner().map_err(|e| err(&partial, e.error()))?;
    file.sync_all().map_err(|e| err(&partial, e))?;
    drop(file);
    let done = dataset.join(PAIRS_FILE);
    std::fs::rename(&partial, &done).map_err(|e| err(&done, e))?;
    Ok((done, counts))
}
