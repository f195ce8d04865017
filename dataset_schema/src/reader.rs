//! Random access to a dataset's frames and pairs: where every record and image lies in the
//! two files, from their MCAP indexes (src/index.rs), with the small records decoded. No
//! I/O: it works on the files' bytes; `dataset.rs` maps the files and is what callers open.

use std::collections::BTreeMap;
use std::path::Path;

use crate::index::{message_ranges, MessageAt};
use crate::pairs::{FramePeople, PairRecord, TOPIC_PAIRS, TOPIC_PAIR_EDITED, TOPIC_PAIR_MASK, TOPIC_PAIR_PATCH, TOPIC_PEOPLE};
use crate::people::PeopleLayout;
use crate::{CompressedImage, FrameRecord, SchemaError, SchemaResult, TOPIC_CAMERA, TOPIC_FRAMES, TOPIC_OBSTACLES};

/// Records a long pass over a dataset reads between two releases of the pages it made
/// resident (the index's own pass, the orchestrator's sends, the report's): often enough that
/// its memory stays flat, rarely enough that the pages it reads next are still mapped.
pub const RELEASE_EVERY_READS: u64 = 32;

/// Whether a pass that has read `reads_done` records lets its pages go now.
pub fn release_due(reads_done: u64) -> bool {
    reads_done > 0 && reads_done.is_multiple_of(RELEASE_EVERY_READS)
}

/// A file as `DatasetIndex::build` reads it.
#[derive(Clone, Copy)]
pub struct IndexedFile<'a> {
    pub bytes: &'a [u8],
    pub summary: &'a crate::index::Summary,
    /// What errors name.
    pub path: &'a Path,
    /// Told each (offset, length) of the file the index has finished reading: every chunk
    /// after its checksum, and the whole file now and then while records decode.
    pub done: &'a dyn Fn(usize, usize),
}

/// A byte range (start, length) of a file, checked against it when the index was built.
pub type Range = (usize, usize);

pub struct FrameEntry {
    pub record: FrameRecord,
    pub record_at: Range,
    pub image_at: Range,
    pub obstacles_at: Option<Range>,
    pub people_at: Option<Range>,
}

impl FrameEntry {
    pub fn key(&self) -> (String, u32) {
        (self.record.bag.clone(), self.record.index)
    }
}

pub struct PairEntry {
    pub record: PairRecord,
    pub record_at: Range,
    /// The patch image (2.0), or the whole edited image (1.x).
    pub patch_at: Range,
    pub mask_at: Range,
}

pub struct DatasetIndex {
    pub frames: BTreeMap<(String, u32), FrameEntry>,
    /// How `pairs.mcap` stores its people (from its format version).
    pub people_layout: PeopleLayout,
    /// In file order: frames by (bag, index), each frame's pairs in variant order.
    pub pairs: Vec<PairEntry>,
    pub pair_by_id: BTreeMap<String, usize>,
}

fn by_sequence(list: Option<&Vec<MessageAt>>) -> BTreeMap<u32, Range> {
    list.into_iter().flatten().map(|m| (m.sequence, m.data)).collect()
}

/// The bytes of a range the index found (so within the file).
pub fn slice(map: &[u8], r: Range) -> &[u8] {
    &map[r.0..r.0 + r.1]
}

/// The data of a stored `sensor_msgs/CompressedImage` (JPEG or PNG bytes) and its format.
pub fn image_data(map: &[u8], r: Range) -> SchemaResult<(&str, &[u8])> {
    let img = CompressedImage::decode(slice(map, r))?;
    Ok((img.format, img.data))
}

fn in_file(file: &Path, e: SchemaError) -> SchemaError {
    SchemaError::InFile { file: file.to_owned(), source: Box::new(e) }
}

fn inconsistent(file: &Path, what: String) -> SchemaError {
    SchemaError::Inconsistent { file: file.to_owned(), what }
}

impl DatasetIndex {
    /// From the bytes of frames.mcap and, for a built dataset, pairs.mcap, with their
    /// summaries; the paths name the files in errors.
    /// The index of `frames.mcap` and, when built, `pairs.mcap`: each a file's bytes, its
    /// summary, its path, and what to tell of each range the index has finished reading
    /// (every chunk after its checksum, the whole file now and then while records decode).
    pub fn build(frames: IndexedFile, pairs_file: Option<IndexedFile>, people_layout: PeopleLayout) -> SchemaResult<Self> {
        let IndexedFile { bytes: frames_mcap, summary: frames_summary, path: frames_path, done: frames_done } = frames;
        let at = message_ranges(frames_mcap, frames_summary, frames_path, frames_done)?;
        let images = by_sequence(at.get(TOPIC_CAMERA));
        let obstacles = by_sequence(at.get(TOPIC_OBSTACLES));
        let mut entries = Vec::with_capacity(at.get(TOPIC_FRAMES).map_or(0, Vec::len));
        for (n, m) in at.get(TOPIC_FRAMES).into_iter().flatten().enumerate() {
            // Each record read maps the file's pages around it (the kernel faults in tens of
            // KiB at once), so the pass lets them go as it goes.
            if release_due(n as u64) {
                frames_done(0, frames_mcap.len());
            }
            let record = FrameRecord::decode(slice(frames_mcap, m.data)).map_err(|e| in_file(frames_path, e))?;
            let image_at = *images.get(&m.sequence).ok_or_else(|| inconsistent(frames_path, format!("frame {} #{} has no image", record.bag, record.index)))?;
            let key = (record.bag.clone(), record.index);
            entries.push((key, FrameEntry { record, record_at: m.data, image_at, obstacles_at: obstacles.get(&m.sequence).copied(), people_at: None }));
        }
        // Built at once, not inserted one by one: inserting keys in order leaves every node of
        // the tree about half full, and the index held twice the memory of its entries. As
        // with insert, of frames with one key the last is kept.
        let mut index: BTreeMap<(String, u32), FrameEntry> = entries.into_iter().collect();
        let mut pairs = Vec::new();
        if let Some(IndexedFile { bytes: map, summary, path, done }) = pairs_file {
            let at = message_ranges(map, summary, path, done)?;
            // 1.x stored whole edited images on their own topic; 2.0 stores patches.
            let patches = at.get(TOPIC_PAIR_PATCH);
            let edited = by_sequence(patches.or(at.get(TOPIC_PAIR_EDITED)));
            let masks = by_sequence(at.get(TOPIC_PAIR_MASK));
            for (n, m) in at.get(TOPIC_PEOPLE).into_iter().flatten().enumerate() {
                if release_due(n as u64) {
                    done(0, map.len());
                }
                let p = FramePeople::decode_layout(slice(map, m.data), people_layout).map_err(|e| in_file(path, e))?;
                if let Some(f) = index.get_mut(&(p.bag, p.frame_index)) {
                    f.people_at = Some(m.data);
                }
            }
            let mut recs: Vec<&MessageAt> = at.get(TOPIC_PAIRS).into_iter().flatten().collect();
            recs.sort_by_key(|m| m.sequence);
            for (n, m) in recs.into_iter().enumerate() {
                if release_due(n as u64) {
                    done(0, map.len());
                }
                let record = PairRecord::decode(slice(map, m.data)).map_err(|e| in_file(path, e))?;
                let missing = |what: &str| inconsistent(path, format!("pair {} has no {what}", record.pair.pair_id));
                let patch_at = *edited.get(&m.sequence).ok_or_else(|| missing("patch image"))?;
                if patches.is_some() && record.pair.patch == crate::patch::PatchRect::default() {
                    return Err(missing("patch rectangle (a 1.x record among 2.0 patches)"));
                }
                let mask_at = *masks.get(&m.sequence).ok_or_else(|| missing("mask"))?;
                if !index.contains_key(&(record.bag.clone(), record.frame_index)) {
                    return Err(inconsistent(
                        path,
                        format!("pair {} is of frame {} #{}, which frames.mcap does not have", record.pair.pair_id, record.bag, record.frame_index),
                    ));
                }
                pairs.push(PairEntry { record, record_at: m.data, patch_at, mask_at });
            }
        }
        frames_done(0, frames_mcap.len());
        if let Some(IndexedFile { bytes: map, done, .. }) = pairs_file {
            done(0, map.len());
        }
        let pair_by_id = pairs.iter().enumerate().map(|(i, p)| (p.record.pair.pair_id.clone(), i)).collect();
        Ok(Self { frames: index, people_layout, pairs, pair_by_id })
    }

    pub fn frame_of(&self, pair: &PairEntry) -> &FrameEntry {
        &self.frames[&(pair.record.bag.clone(), pair.record.frame_index)]
    }
}
