//! The MCAP dataset on disk (layout in `dataset_schema/SPEC.md`).
//!
//! Writing is two-phase so that a failed or interrupted run never leaves a file that looks
//! like a complete dataset: each bag's frames go to a spool file first and join
//! `frames.mcap.partial` only once the whole bag has been labelled; the metadata record goes
//! in last, and only then is the file renamed to `frames.mcap`. Reading is
//! `dataset_schema::dataset::Dataset`, the one reader every verb uses.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use dataset_schema::frame::FRAME_SCHEMA_NAME;
use dataset_schema::image::{IMAGE_SCHEMA, IMAGE_SCHEMA_NAME};
use dataset_schema::obstacles::{Obstacles, OBSTACLES_SCHEMA_NAME};
use dataset_schema::record::Message;
use dataset_schema::{CompressedImage, DatasetMetadata, FrameRecord, METADATA_NAME, TOPIC_CAMERA, TOPIC_FRAMES, TOPIC_OBSTACLES};

use crate::error::{SalsaError, SalsaResult};
use crate::label::LabelledFrame;

pub use dataset_schema::dataset::{Dataset, FRAMES_FILE, PAIRS_FILE};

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
                x: p.xs.clone(),
                y: p.ys.clone(),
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
        let frame_schema = mcap.add_schema(FRAME_SCHEMA_NAME, "ros1msg", FrameRecord::schema().as_bytes()).map_err(mc)?;
        let none = BTreeMap::new();
        let camera_channel = mcap.add_channel(image_schema, TOPIC_CAMERA, "ros1", &none).map_err(mc)?;
        let frames_channel = mcap.add_channel(frame_schema, TOPIC_FRAMES, "ros1", &none).map_err(mc)?;
        let obstacles_schema = mcap.add_schema(OBSTACLES_SCHEMA_NAME, "ros1msg", Obstacles::schema().as_bytes()).map_err(mc)?;
        let obstacles_channel = mcap.add_channel(obstacles_schema, TOPIC_OBSTACLES, "ros1", &none).map_err(mc)?;
        Ok(Self { dir: dir.to_owned(), partial, mcap, camera_channel, frames_channel, obstacles_channel, sequence: 0, spools: 0 })
    }

    /// A spool for one bag's frames; `obstacle_radius_m` and `obstacle_grid_m` are the
    /// label settings its obstacle points were cut with.
    pub fn spool(&mut self, obstacle_radius_m: f64, obstacle_grid_m: f64) -> SalsaResult<Spool> {
        self.spools += 1;
        let path = self.dir.join(format!(".spool-{}", self.spools));
        let file = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(true).open(&path).map_err(|e| ds_err(&path, e))?;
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
