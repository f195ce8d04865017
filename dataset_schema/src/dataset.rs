//! Opening a dataset: the one way every verb, the server and the Python reader read one.
//!
//! This module does the I/O (finding the files, mapping them, reading their metadata and
//! refusing a format it does not know); the parsing is in `index.rs` and `reader.rs`, which
//! work on bytes. Opening a dataset reads its bytes once, for the chunks' checksums, and
//! decodes only the small records; an image is read from the map when it is asked for, and
//! the pages read are let go as the reading goes, so memory stays flat in the dataset's size.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::index::{metadata_record, summary};
use crate::obstacles::Obstacles;
use crate::pairs::{FramePeople, BUILD_METADATA_NAME};
use crate::people::PeopleLayout;
use crate::reader::{image_data, release_due, slice, DatasetIndex, FrameEntry, IndexedFile, PairEntry};
use crate::{DatasetMetadata, FrameRecord, SchemaError, SchemaResult, FORMAT_VERSION, METADATA_NAME};

pub const FRAMES_FILE: &str = "frames.mcap";
pub const PAIRS_FILE: &str = "pairs.mcap";

/// A finished file mapped read-only.
struct Mapped(memmap2::Mmap);

impl Mapped {
    fn open(path: &Path) -> SchemaResult<Self> {
        let io = |source| SchemaError::Io { path: path.to_owned(), source };
        let file = std::fs::File::open(path).map_err(io)?;
        // SAFETY: the map is read-only and salsa never rewrites a finished dataset file in
        // place: files are written under a `.partial` name and renamed when whole, so a
        // reader maps either the old file or the new one. Another program truncating the
        // file under a reader would fault it; that is the contract of memory-mapped reads.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
        Ok(Self(map))
    }

    /// Drops the map's pages from this process's resident memory. They stay in the page
    /// cache, and the next read of one maps it again: reading a file through a map otherwise
    /// leaves every page it touched resident, so a process that reads each image of a large
    /// dataset once (the open's checksums, a build, a report) would grow to the file's size.
    fn release(&self) {
        self.release_range(0, self.0.len());
    }

    /// `release` for the pages of `len` bytes at `offset` (and the pages they share with
    /// their neighbours, which a later read maps again like any other).
    fn release_range(&self, offset: usize, len: usize) {
        if len == 0 || offset.saturating_add(len) > self.0.len() {
            return;
        }
        // SAFETY: the map is read-only and shared, so MADV_DONTNEED only unmaps pages: a
        // later read refaults the same bytes from the file (the contract above), and no
        // reference into the map sees other data. A failure leaves the pages where they are.
        #[allow(unsafe_code)]
        let _ = unsafe { self.0.unchecked_advise_range(memmap2::UncheckedAdvice::DontNeed, offset, len) };
    }
}

impl std::ops::Deref for Mapped {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        &self.0
    }
}

/// Refuses a `format_version` whose major this reader does not know (SPEC.md, "Versioning").
pub fn check_format_version(file: &Path, found: &str) -> SchemaResult<()> {
    let major = crate::metadata::major_version;
    // 2.0 changed only how pairs are stored; every reader here still reads 1.x.
    if matches!((major(found), major(FORMAT_VERSION)), (Some(m), Some(known)) if (1..=known).contains(&m)) {
        Ok(())
    } else {
        Err(SchemaError::UnknownVersion { file: file.to_owned(), found: found.to_owned(), known: FORMAT_VERSION })
    }
}

/// A dataset folder (or its `frames.mcap`), opened.
pub struct Dataset {
    dir: PathBuf,
    frames_path: PathBuf,
    pairs_path: PathBuf,
    frames: Mapped,
    pairs: Option<Mapped>,
    metadata: DatasetMetadata,
    build_metadata: Option<BTreeMap<String, String>>,
    index: DatasetIndex,
}

/// A dataset's files mapped, with their summaries and metadata records: what is read before
/// any chunk. Deciding whether a dataset is up to date needs no more (`Dataset::metadata_of`);
/// `Dataset::open` goes on to check every chunk and index every message.
struct Headers {
    dir: PathBuf,
    frames_path: PathBuf,
    pairs_path: PathBuf,
    frames: Mapped,
    frames_summary: crate::index::Summary,
    metadata: DatasetMetadata,
    pairs: Option<(Mapped, crate::index::Summary)>,
    build_metadata: Option<BTreeMap<String, String>>,
}

impl Headers {
    fn read(path: &Path) -> SchemaResult<Self> {
        let (dir, frames_path) =
            if path.is_dir() { (path.to_owned(), path.join(FRAMES_FILE)) } else { (path.parent().unwrap_or(Path::new(".")).to_owned(), path.to_owned()) };
        if !frames_path.exists() {
            let why = if frames_path.with_extension("mcap.partial").exists() {
                "the dataset is incomplete: only frames.mcap.partial exists (the run that wrote it failed or was interrupted)"
            } else {
                "no frames.mcap: not a salsa dataset"
            };
            return Err(SchemaError::NotADataset { path: path.to_owned(), why });
        }
        let frames = Mapped::open(&frames_path)?;
        let frames_summary = summary(&frames, &frames_path)?;
        let meta = metadata_record(&frames, &frames_summary, METADATA_NAME, &frames_path)?
            .ok_or_else(|| SchemaError::Inconsistent { file: frames_path.clone(), what: format!("no `{METADATA_NAME}` metadata record") })?;
        if let Some(v) = meta.get("format_version") {
            check_format_version(&frames_path, v)?;
        }
        let metadata = DatasetMetadata::from_map(&meta).map_err(|what| SchemaError::Inconsistent { file: frames_path.clone(), what })?;

        // A folder without pairs.mcap has no pairs, even if pairs.mcap.partial is there.
        let pairs_path = dir.join(PAIRS_FILE);
        let pairs = if pairs_path.exists() {
            let map = Mapped::open(&pairs_path)?;
            let s = summary(&map, &pairs_path)?;
            Some((map, s))
        } else {
            None
        };
        let build_metadata = match &pairs {
            Some((m, s)) => metadata_record(m, s, BUILD_METADATA_NAME, &pairs_path)?,
            None => None,
        };
        if let Some(v) = build_metadata.as_ref().and_then(|m| m.get("format_version")) {
            check_format_version(&pairs_path, v)?;
        }
        Ok(Self { dir, frames_path, pairs_path, frames, frames_summary, metadata, pairs, build_metadata })
    }
}

impl Dataset {
    /// The metadata of `frames.mcap` and, where the dataset is built, `pairs.mcap`'s build
    /// record, read from the files' summaries alone: no chunk is read, so this takes the
    /// same time for any dataset (the summaries' own checksums are checked).
    pub fn metadata_of(path: &Path) -> SchemaResult<(DatasetMetadata, Option<BTreeMap<String, String>>)> {
        let h = Headers::read(path)?;
        Ok((h.metadata, h.build_metadata))
    }

    pub fn open(path: &Path) -> SchemaResult<Self> {
        let Headers { dir, frames_path, pairs_path, frames, frames_summary, metadata, pairs, build_metadata } = Headers::read(path)?;
        let (pairs, pairs_summary) = match pairs {
            Some((m, s)) => (Some(m), Some(s)),
            None => (None, None),
        };
        // The checksums read every byte of both files: pages are let go once read.
        let frames_done = |at, len| frames.release_range(at, len);
        let pairs_done = |at, len| {
            if let Some(p) = &pairs {
                p.release_range(at, len);
            }
        };
        let index = DatasetIndex::build(
            IndexedFile { bytes: &frames, summary: &frames_summary, path: &frames_path, done: &frames_done },
            pairs.as_deref().zip(pairs_summary.as_ref()).map(|(bytes, summary)| IndexedFile {
                bytes,
                summary,
                path: pairs_path.as_path(),
                done: &pairs_done as &dyn Fn(usize, usize),
            }),
            PeopleLayout::of_version(build_metadata.as_ref().and_then(|m| m.get("format_version")).map(String::as_str)),
        )?;
        Ok(Self { dir, frames_path, pairs_path, frames, pairs, metadata, build_metadata, index })
    }

    /// Drops the pages of both files that reads so far made resident (the page cache keeps
    /// them): what a long pass over the images calls now and then, so that its memory stays
    /// flat in the dataset's size.
    pub fn release_resident(&self) {
        self.frames.release();
        if let Some(p) = &self.pairs {
            p.release();
        }
    }

    /// `release_resident` once every RELEASE_EVERY_READS records: what each long pass
    /// (the orchestrator's sends, the report's reads) calls with the count read so far.
    pub fn release_resident_after(&self, reads_done: u64) {
        if release_due(reads_done) {
            self.release_resident();
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
    pub fn frames_path(&self) -> &Path {
        &self.frames_path
    }
    pub fn pairs_path(&self) -> &Path {
        &self.pairs_path
    }
    pub fn metadata(&self) -> &DatasetMetadata {
        &self.metadata
    }
    /// The `salsa.build` record of `pairs.mcap` (job, seed, worker config, counts, status);
    /// None when the dataset is not built.
    pub fn build_metadata(&self) -> Option<&BTreeMap<String, String>> {
        self.build_metadata.as_ref()
    }
    pub fn is_built(&self) -> bool {
        self.pairs.is_some()
    }
    pub fn index(&self) -> &DatasetIndex {
        &self.index
    }

    /// Every frame in (bag, index) order.
    pub fn frames(&self) -> impl Iterator<Item = &FrameEntry> {
        self.index.frames.values()
    }
    /// Every frame record in time order (stamp, bag, index), as `salsa inspect frames` lists them.
    pub fn frames_in_time_order(&self) -> Vec<&FrameRecord> {
        let mut out: Vec<&FrameRecord> = self.index.frames.values().map(|f| &f.record).collect();
        out.sort_by(|a, b| (a.stamp_ns, &a.bag, a.index).cmp(&(b.stamp_ns, &b.bag, b.index)));
        out
    }
    pub fn frame(&self, bag: &str, index: u32) -> Option<&FrameEntry> {
        self.index.frames.get(&(bag.to_owned(), index))
    }
    /// The frame's stored `salsa_msgs/Frame` message.
    pub fn frame_record_bytes(&self, f: &FrameEntry) -> &[u8] {
        slice(&self.frames, f.record_at)
    }
    /// The frame's camera image as stored: its format string and bytes.
    pub fn image(&self, f: &FrameEntry) -> SchemaResult<(&str, &[u8])> {
        image_data(&self.frames, f.image_at).map_err(|e| self.in_frames(e))
    }
    /// The frame's stored `salsa_msgs/Obstacles` message; empty when it had no scan.
    pub fn obstacles_bytes(&self, f: &FrameEntry) -> &[u8] {
        f.obstacles_at.map_or(&[][..], |r| slice(&self.frames, r))
    }
    pub fn obstacles(&self, f: &FrameEntry) -> SchemaResult<Option<Obstacles>> {
        f.obstacles_at.map(|r| Obstacles::decode(slice(&self.frames, r)).map_err(|e| self.in_frames(e))).transpose()
    }
    /// The frame's stored `salsa_msgs/FramePeople` message, in the layout of the dataset's
    /// format (`index().people_layout`); empty when the dataset is not built.
    pub fn people_bytes(&self, f: &FrameEntry) -> &[u8] {
        match (f.people_at, &self.pairs) {
            (Some(r), Some(map)) => slice(map, r),
            _ => &[],
        }
    }
    pub fn people(&self, f: &FrameEntry) -> SchemaResult<Option<FramePeople>> {
        let bytes = self.people_bytes(f);
        if bytes.is_empty() {
            return Ok(None);
        }
        FramePeople::decode_layout(bytes, self.index.people_layout).map(Some).map_err(|e| self.in_pairs(e))
    }

    /// Every pair in file order: frames by (bag, index), each frame's pairs in variant order.
    pub fn pairs(&self) -> &[PairEntry] {
        &self.index.pairs
    }
    pub fn pair_position(&self, pair_id: &str) -> Option<usize> {
        self.index.pair_by_id.get(pair_id).copied()
    }
    pub fn frame_of(&self, p: &PairEntry) -> &FrameEntry {
        self.index.frame_of(p)
    }
    /// The pair's stored `salsa_msgs/PairRecord` message.
    pub fn pair_record_bytes(&self, p: &PairEntry) -> &[u8] {
        slice(self.pairs_map(), p.record_at)
    }
    /// The pair's patch (2.0; the whole edited image in 1.x) and the edit mask over it, PNG
    /// bytes as stored; `p.record.pair.patch` says where the patch lies.
    pub fn pair_images(&self, p: &PairEntry) -> SchemaResult<(&[u8], &[u8])> {
        let map = self.pairs_map();
        let edited = image_data(map, p.patch_at).map_err(|e| self.in_pairs(e))?.1;
        let mask = image_data(map, p.mask_at).map_err(|e| self.in_pairs(e))?.1;
        Ok((edited, mask))
    }

    fn pairs_map(&self) -> &[u8] {
        // Pair entries exist only when pairs.mcap was mapped.
        self.pairs.as_deref().unwrap_or(&[])
    }
    fn in_frames(&self, e: SchemaError) -> SchemaError {
        SchemaError::InFile { file: self.frames_path.clone(), source: Box::new(e) }
    }
    fn in_pairs(&self, e: SchemaError) -> SchemaError {
        SchemaError::InFile { file: self.pairs_path.clone(), source: Box::new(e) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_major_version_is_refused_with_both_versions() {
        let f = Path::new("/d/frames.mcap");
        assert!(check_format_version(f, "1.0").is_ok());
        assert!(check_format_version(f, "1.7").is_ok());
        assert!(check_format_version(f, "2.0").is_ok());
        assert!(check_format_version(f, "3.0").is_ok());
        for v in ["4.0", "0.9", "", "x.1"] {
            let e = check_format_version(f, v).unwrap_err().to_string();
            assert!(e.contains("/d/frames.mcap") && e.contains(&format!("{v:?}")) && e.contains(FORMAT_VERSION), "{e}");
        }
    }
}
