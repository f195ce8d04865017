//! The MCAP dataset on disk (layout in `dataset_schema/SPEC.md`).
//!
//! Writing is two-phase so that a failed or interrupted run never leaves a file that looks
//! like a complete dataset: each bag's frames go to a spool file first and join
//! `frames.mcap.partial` only once the whole bag has been labelled; the metadata record goes
//! in last, and only then is the file renamed to `frames.mcap`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use dataset_schema::frame::{FRAME_SCHEMA, FRAME_SCHEMA_NAME};
use dataset_schema::image::{IMAGE_SCHEMA, IMAGE_SCHEMA_NAME};
use dataset_schema::obstacles::{Obstacles, OBSTACLES_SCHEMA, OBSTACLES_SCHEMA_NAME};
use dataset_schema::{CompressedImage, DatasetMetadata, FrameRecord, METADATA_NAME, TOPIC_CAMERA, TOPIC_FRAMES, TOPIC_OBSTACLES};

use crate::error::{SalsaError, SalsaResult};
use crate::label::LabelledFrame;

pub const FRAMES_FILE: &str = "frames.mcap";

fn ds_err(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

/// Frames of one bag, held on disk until the bag is known to be good.
pub struct Spool {
    path: PathBuf,
    out: BufWriter<File>,
    pub frames: u64,
    obstacle_radius_m: f32,
    obstacle_grid_m: f32,
}

impl Spool {
    pub fn push(&mut self, f: &LabelledFrame) -> SalsaResult<()> {
        let rec = f.record.encode();
        let obstacles = match &f.obstacles {
            Some(p) => Obstacles {
                bag: f.record.bag.clone(),
                index: f.record.index,
                stamp_ns: f.record.stamp_ns,
                radius_m: self.obstacle_radius_m,
                grid_m: self.obstacle_grid_m,
                xs: p.xs.clone(),
                ys: p.ys.clone(),
            }
            .encode(),
            None => Vec::new(),
        };
        let io = |e: std::io::Error| ds_err(&self.path, e);
        for part in [rec.as_slice(), f.image_format.as_bytes(), f.image.as_slice(), obstacles.as_slice()] {
            self.out.write_all(&(part.len() as u64).to_le_bytes()).map_err(io)?;
            self.out.write_all(part).map_err(io)?;
        }
        self.frames += 1;
        Ok(())
    }
}

pub struct DatasetWriter {
    dir: PathBuf,
    partial: PathBuf,
    mcap: mcap::Writer<BufWriter<File>>,
    camera_channel: u16,
    frames_channel: u16,
    obstacles_channel: u16,
    sequence: u32,
    spools: u32,
}

impl DatasetWriter {
    pub fn create(dir: &Path) -> SalsaResult<Self> {
        std::fs::create_dir_all(dir).map_err(|e| ds_err(dir, format!("cannot create the folder: {e}")))?;
        // Spools of a run that was killed hold nothing that was committed.
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(".spool-") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let partial = dir.join(format!("{FRAMES_FILE}.partial"));
        let file = File::create(&partial).map_err(|e| ds_err(&partial, e))?;
        let mc = |e: mcap::McapError| ds_err(&partial, e);
        let mut mcap = mcap::WriteOptions::new()
            .profile("ros1")
            .library(crate::TOOL_VERSION)
            .compression(None)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mc)?;
        let image_schema = mcap.add_schema(IMAGE_SCHEMA_NAME, "ros1msg", IMAGE_SCHEMA.as_bytes()).map_err(mc)?;
        let frame_schema = mcap.add_schema(FRAME_SCHEMA_NAME, "ros1msg", FRAME_SCHEMA.as_bytes()).map_err(mc)?;
        let none = BTreeMap::new();
        let camera_channel = mcap.add_channel(image_schema, TOPIC_CAMERA, "ros1", &none).map_err(mc)?;
        let frames_channel = mcap.add_channel(frame_schema, TOPIC_FRAMES, "ros1", &none).map_err(mc)?;
        let obstacles_schema = mcap.add_schema(OBSTACLES_SCHEMA_NAME, "ros1msg", OBSTACLES_SCHEMA.as_bytes()).map_err(mc)?;
        let obstacles_channel = mcap.add_channel(obstacles_schema, TOPIC_OBSTACLES, "ros1", &none).map_err(mc)?;
        Ok(Self { dir: dir.to_owned(), partial, mcap, camera_channel, frames_channel, obstacles_channel, sequence: 0, spools: 0 })
    }

    /// A spool for one bag's frames; `obstacle_radius_m` and `obstacle_grid_m` are the
    /// label settings its obstacle points were cut with.
    pub fn spool(&mut self, obstacle_radius_m: f64, obstacle_grid_m: f64) -> SalsaResult<Spool> {
        self.spools += 1;
        let path = self.dir.join(format!(".spool-{}", self.spools));
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .map_err(|e| ds_err(&path, e))?;
        Ok(Spool {
            path,
            out: BufWriter::with_capacity(1 << 20, file),
            frames: 0,
            obstacle_radius_m: obstacle_radius_m as f32,
            obstacle_grid_m: obstacle_grid_m as f32,
        })
    }

    /// Moves a good bag's frames into the dataset.
    pub fn commit(&mut self, spool: Spool) -> SalsaResult<()> {
        let Spool { path, out, .. } = spool;
        let io = |e: std::io::Error| ds_err(&path, e);
        let mut file = out.into_inner().map_err(|e| ds_err(&path, e.error()))?;
        file.rewind().map_err(io)?;
        let mut r = BufReader::with_capacity(1 << 20, file);
        let mut parts: [Vec<u8>; 4] = Default::default();
        'frames: loop {
            for (i, part) in parts.iter_mut().enumerate() {
                let mut len = [0u8; 8];
                match r.read_exact(&mut len) {
                    Ok(()) => {}
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof && i == 0 => break 'frames,
                    Err(e) => return Err(io(e)),
                }
                part.resize(u64::from_le_bytes(len) as usize, 0);
                r.read_exact(part).map_err(io)?;
            }
            let rec = FrameRecord::decode(&parts[0]).map_err(|e| ds_err(&path, e))?;
            let format = std::str::from_utf8(&parts[1]).map_err(|e| ds_err(&path, e))?;
            self.write_frame(&rec, format, &parts[2], &parts[3])?;
        }
        drop(r);
        std::fs::remove_file(&path).map_err(io)
    }

    /// Throws a failed bag's frames away.
    pub fn discard(&mut self, spool: Spool) {
        let Spool { path, out, .. } = spool;
        drop(out);
        let _ = std::fs::remove_file(path);
    }

    fn write_frame(&mut self, rec: &FrameRecord, format: &str, jpeg: &[u8], obstacles: &[u8]) -> SalsaResult<()> {
        let t = rec.stamp_ns.max(0) as u64;
        let seq = self.sequence;
        self.sequence += 1;
        let image = CompressedImage { seq: rec.index, stamp_ns: rec.stamp_ns, frame_id: "camera", format, data: jpeg }.encode();
        let mc = |e: mcap::McapError| ds_err(&self.partial, e);
        let header = |channel_id| mcap::records::MessageHeader { channel_id, sequence: seq, log_time: t, publish_time: t };
        self.mcap.write_to_known_channel(&header(self.camera_channel), &image).map_err(mc)?;
        self.mcap.write_to_known_channel(&header(self.frames_channel), &rec.encode()).map_err(mc)?;
        if !obstacles.is_empty() {
            self.mcap.write_to_known_channel(&header(self.obstacles_channel), obstacles).map_err(mc)?;
        }
        Ok(())
    }

    /// Writes the metadata, closes the file and gives it its final name.
    pub fn finish(mut self, meta: &DatasetMetadata) -> SalsaResult<PathBuf> {
        let mc = |e: mcap::McapError| ds_err(&self.partial, e);
        self.mcap.write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata: meta.to_map() }).map_err(mc)?;
        self.mcap.finish().map_err(mc)?;
        let file = self.mcap.into_inner().into_inner().map_err(|e| ds_err(&self.partial, e.error()))?;
        file.sync_all().map_err(|e| ds_err(&self.partial, e))?;
        drop(file);
        let done = self.dir.join(FRAMES_FILE);
        std::fs::rename(&self.partial, &done).map_err(|e| ds_err(&done, e))?;
        Ok(done)
    }
}

/// The named metadata record of an MCAP file, found through its summary.
fn metadata_record(path: &Path, map: &[u8], name: &str) -> SalsaResult<BTreeMap<String, String>> {
    let summary = mcap::Summary::read(map).map_err(|e| ds_err(path, e))?.ok_or_else(|| ds_err(path, "no summary section"))?;
    let idx = summary.metadata_indexes.iter().find(|m| m.name == name).ok_or_else(|| ds_err(path, format!("no `{name}` metadata record")))?;
    Ok(mcap::read::metadata(map, idx).map_err(|e| ds_err(path, e))?.metadata)
}

/// A finished dataset, read through its MCAP summary and index.
pub struct DatasetReader {
    pub path: PathBuf,
    map: memmap2::Mmap,
}

impl DatasetReader {
    pub fn open(dataset: &Path) -> SalsaResult<Self> {
        let path = if dataset.is_dir() { dataset.join(FRAMES_FILE) } else { dataset.to_owned() };
        if !path.exists() {
            let partial = path.with_extension("mcap.partial");
            let why = if partial.exists() {
                "the dataset is incomplete: only frames.mcap.partial exists (the run that wrote it failed or was interrupted)"
            } else {
                "no frames.mcap: not a salsa dataset"
            };
            return Err(ds_err(dataset, why));
        }
        let file = File::open(&path).map_err(|e| ds_err(&path, e))?;
        // Read-only map of a finished dataset file, which nothing rewrites in place.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| ds_err(&path, e))?;
        Ok(Self { path, map })
    }

    pub fn metadata(&self) -> SalsaResult<DatasetMetadata> {
        let m = metadata_record(&self.path, &self.map, METADATA_NAME)?;
        DatasetMetadata::from_map(&m).map_err(|e| ds_err(&self.path, e))
    }

    /// Every frame record, sorted by (stamp, bag, index).
    pub fn frames(&self) -> SalsaResult<Vec<FrameRecord>> {
        let mut out = Vec::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == TOPIC_FRAMES {
                out.push(FrameRecord::decode(&m.data).map_err(|e| ds_err(&self.path, e))?);
            }
        }
        out.sort_by(|a, b| (a.stamp_ns, &a.bag, a.index).cmp(&(b.stamp_ns, &b.bag, b.index)));
        Ok(out)
    }
}

/// `pairs.mcap` of a built dataset.
pub struct PairsReader {
    pub path: PathBuf,
    map: memmap2::Mmap,
}

/// One pair with its images (PNG bytes as stored).
pub struct PairWithImages<'a> {
    pub record: dataset_schema::pairs::PairRecord,
    pub edited_png: std::borrow::Cow<'a, [u8]>,
    pub mask_png: std::borrow::Cow<'a, [u8]>,
}

impl PairsReader {
    pub fn open(dataset: &Path) -> SalsaResult<Option<Self>> {
        let path = dataset.join(crate::build::assemble::PAIRS_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let file = File::open(&path).map_err(|e| ds_err(&path, e))?;
        // Read-only map of a finished dataset file, which nothing rewrites in place.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| ds_err(&path, e))?;
        Ok(Some(Self { path, map }))
    }

    /// The `salsa.build` metadata record: job, seed, worker config, counts, status.
    pub fn metadata(&self) -> SalsaResult<BTreeMap<String, String>> {
        metadata_record(&self.path, &self.map, dataset_schema::pairs::BUILD_METADATA_NAME)
    }

    /// Every pair with its images, in file order (frames in (bag, index) order).
    pub fn for_each(&self, mut f: impl FnMut(PairWithImages<'_>) -> SalsaResult<()>) -> SalsaResult<()> {
        use dataset_schema::pairs::*;
        let mut rec: Option<PairRecord> = None;
        let mut edited: Option<std::borrow::Cow<'_, [u8]>> = None;
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            match m.channel.topic.as_str() {
                TOPIC_PAIRS => rec = Some(PairRecord::decode(&m.data).map_err(|e| ds_err(&self.path, e))?),
                TOPIC_PAIR_EDITED => edited = Some(image_data(m.data)?),
                TOPIC_PAIR_MASK => {
                    let (Some(record), Some(edited_png)) = (rec.take(), edited.take()) else {
                        return Err(ds_err(&self.path, format!("mask {} without its pair record and edited image", m.sequence)));
                    };
                    f(PairWithImages { record, edited_png, mask_png: image_data(m.data)? })?;
                }
                _ => {}
            }
        }
        Ok(())
    }

    pub fn pairs(&self) -> SalsaResult<Vec<dataset_schema::pairs::PairRecord>> {
        let mut out = Vec::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == dataset_schema::pairs::TOPIC_PAIRS {
                out.push(dataset_schema::pairs::PairRecord::decode(&m.data).map_err(|e| ds_err(&self.path, e))?);
            }
        }
        Ok(out)
    }

    pub fn people(&self) -> SalsaResult<BTreeMap<(String, u32), dataset_schema::pairs::FramePeople>> {
        let mut out = BTreeMap::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == dataset_schema::pairs::TOPIC_PEOPLE {
                let p = dataset_schema::pairs::FramePeople::decode(&m.data).map_err(|e| ds_err(&self.path, e))?;
                out.insert((p.bag.clone(), p.frame_index), p);
            }
        }
        Ok(out)
    }
}

fn image_data(data: std::borrow::Cow<'_, [u8]>) -> SalsaResult<std::borrow::Cow<'_, [u8]>> {
    let bad = |e: dataset_schema::SchemaError| SalsaError::Dataset { path: "pairs.mcap".into(), what: e.to_string() };
    Ok(match data {
        std::borrow::Cow::Borrowed(b) => std::borrow::Cow::Borrowed(CompressedImage::decode(b).map_err(bad)?.data),
        std::borrow::Cow::Owned(v) => std::borrow::Cow::Owned(CompressedImage::decode(&v).map_err(bad)?.data.to_vec()),
    })
}

impl DatasetReader {
    /// The obstacle points of every frame that had a scan, by (bag, index).
    pub fn obstacles(&self) -> SalsaResult<BTreeMap<(String, u32), crate::geometry::PlanePoints>> {
        let mut out = BTreeMap::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == TOPIC_OBSTACLES {
                let o = Obstacles::decode(&m.data).map_err(|e| ds_err(&self.path, e))?;
                out.insert((o.bag, o.index), crate::geometry::PlanePoints { xs: o.xs, ys: o.ys });
            }
        }
        Ok(out)
    }

    /// The camera JPEGs of the given frames only, by (bag, index): one pass over the small
    /// frame records to find their sequences, one to copy just those images.
    pub fn images_for(&self, wanted: &std::collections::BTreeSet<(String, u32)>) -> SalsaResult<BTreeMap<(String, u32), Vec<u8>>> {
        let mut seqs: BTreeMap<u32, (String, u32)> = BTreeMap::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == TOPIC_FRAMES {
                let f = FrameRecord::decode(&m.data).map_err(|e| ds_err(&self.path, e))?;
                let key = (f.bag, f.index);
                if wanted.contains(&key) {
                    seqs.insert(m.sequence, key);
                }
            }
        }
        let mut out = BTreeMap::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == TOPIC_CAMERA {
                if let Some(key) = seqs.get(&m.sequence) {
                    out.insert(key.clone(), CompressedImage::decode(&m.data).map_err(|e| ds_err(&self.path, e))?.data.to_vec());
                }
            }
        }
        Ok(out)
    }

    /// The camera JPEG of every frame, by (bag, index).
    pub fn images(&self) -> SalsaResult<BTreeMap<(String, u32), Vec<u8>>> {
        let mut by_seq: BTreeMap<u32, Vec<u8>> = BTreeMap::new();
        let mut keys: BTreeMap<u32, (String, u32)> = BTreeMap::new();
        for m in mcap::MessageStream::new(&self.map).map_err(|e| ds_err(&self.path, e))? {
            let m = m.map_err(|e| ds_err(&self.path, e))?;
            if m.channel.topic == TOPIC_CAMERA {
                by_seq.insert(m.sequence, CompressedImage::decode(&m.data).map_err(|e| ds_err(&self.path, e))?.data.to_vec());
            } else if m.channel.topic == TOPIC_FRAMES {
                let f = FrameRecord::decode(&m.data).map_err(|e| ds_err(&self.path, e))?;
                keys.insert(m.sequence, (f.bag, f.index));
            }
        }
        Ok(keys.into_iter().filter_map(|(s, k)| by_seq.remove(&s).map(|v| (k, v))).collect())
    }
}
