//! Work items from `frames.mcap`: every frame, in (bag, index) order, with its image left in
//! the mapped file until the item is sent.

use std::collections::BTreeMap;
use std::path::Path;

use dataset_schema::work::{CameraModel, WorkItem};
use dataset_schema::{CompressedImage, FrameRecord, TOPIC_CAMERA, TOPIC_FRAMES};

use crate::config::Config;
use crate::error::{SalsaError, SalsaResult};

#[derive(Debug, Clone)]
pub struct ItemSpec {
    pub bag: String,
    pub index: u32,
    pub stamp_ns: i64,
    pub frame: FrameRecord,
    /// The image message's bytes in the mapped file (uncompressed chunks, as salsa writes).
    image_at: (usize, usize),
    camera: CameraModel,
}

impl ItemSpec {
    pub fn key(&self) -> (String, u32) {
        (self.bag.clone(), self.index)
    }
    pub fn item_id(&self) -> String {
        format!("{}/{}", self.bag, self.index)
    }
}

pub struct Frames {
    map: memmap2::Mmap,
    pub items: Vec<ItemSpec>,
}

fn err(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

impl Frames {
    pub fn open(frames_mcap: &Path, robots: &BTreeMap<String, String>, config: &Config) -> SalsaResult<Self> {
        let file = std::fs::File::open(frames_mcap).map_err(|e| err(frames_mcap, e))?;
        // Read-only map of a finished dataset file, which nothing rewrites in place.
        #[allow(unsafe_code)]
        let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| err(frames_mcap, e))?;
        let summary = mcap::Summary::read(&map).map_err(|e| err(frames_mcap, e))?.ok_or_else(|| err(frames_mcap, "no summary"))?;
        let camera_ids: Vec<u16> = summary.channels.values().filter(|c| c.topic == TOPIC_CAMERA).map(|c| c.id).collect();
        let images = image_ranges(&map, &camera_ids).map_err(|w| err(frames_mcap, w))?;
        let mut frames: BTreeMap<u32, FrameRecord> = BTreeMap::new();
        for m in mcap::MessageStream::new(&map).map_err(|e| err(frames_mcap, e))? {
            let m = m.map_err(|e| err(frames_mcap, e))?;
            if m.channel.topic == TOPIC_FRAMES {
                frames.insert(m.sequence, FrameRecord::decode(&m.data).map_err(|e| err(frames_mcap, e))?);
            }
        }
        let mut items = Vec::with_capacity(frames.len());
        for (seq, frame) in frames {
            let image_at = *images.get(&seq).ok_or_else(|| err(frames_mcap, format!("frame message {seq} has no image")))?;
            let robot = robots.get(&frame.bag).ok_or_else(|| err(frames_mcap, format!("bag {} is not in the metadata", frame.bag)))?;
            let p = config.profile(robot).ok_or_else(|| err(frames_mcap, format!("unknown robot {robot}")))?;
            let c = &p.camera;
            let camera = CameraModel {
                width: c.width,
                height: c.height,
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                mount_xyz: c.mount.xyz,
                mount_rpy: c.mount.rpy,
                base_height_m: p.base_height_m,
            };
            items.push(ItemSpec { bag: frame.bag.clone(), index: frame.index, stamp_ns: frame.stamp_ns, frame, image_at, camera });
        }
        items.sort_by_key(|a| a.key());
        Ok(Self { map, items })
    }

    /// The encoded work item of `items[i]`.
    pub fn work_item(&self, i: usize, dataset_seed: u64, options_json: &str) -> SalsaResult<Vec<u8>> {
        let it = &self.items[i];
        let (at, len) = it.image_at;
        let img = CompressedImage::decode(&self.map[at..at + len]).map_err(|e| SalsaError::Dataset { path: "frames.mcap".into(), what: e.to_string() })?;
        Ok(WorkItem {
            item_id: it.item_id(),
            bag: it.bag.clone(),
            frame_index: it.index,
            stamp_ns: it.stamp_ns,
            dataset_seed,
            waypoints: it.frame.waypoints,
            camera: it.camera.clone(),
            image_format: img.format.to_owned(),
            image: img.data.to_vec(),
            options_json: options_json.to_owned(),
        }
        .encode())
    }

    /// The camera JPEG of `items[i]`, as stored.
    pub fn image(&self, i: usize) -> SalsaResult<&[u8]> {
        let (at, len) = self.items[i].image_at;
        CompressedImage::decode(&self.map[at..at + len])
            .map(|m| m.data)
            .map_err(|e| SalsaError::Dataset { path: "frames.mcap".into(), what: e.to_string() })
    }
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;

/// Byte ranges of the given channels' message data in the file, by sequence: the MCAP
/// record framing (opcode, u64 length) walked over uncompressed chunks, as salsa writes them,
/// so images can be read from the map when they are sent instead of held in memory.
fn image_ranges(map: &[u8], channels: &[u16]) -> Result<BTreeMap<u32, (usize, usize)>, String> {
    let u64_at = |b: &[u8], at: usize| -> Result<u64, String> {
        b.get(at..at + 8).map(|s| u64::from_le_bytes(s.try_into().expect("8"))).ok_or_else(|| format!("record runs past the end at byte {at}"))
    };
    if !map.starts_with(MCAP_MAGIC) {
        return Err("not an MCAP file".into());
    }
    let mut out = BTreeMap::new();
    let mut pos = MCAP_MAGIC.len();
    while pos + 9 <= map.len() {
        let op = map[pos];
        let len = u64_at(map, pos + 1)? as usize;
        let body = pos + 9;
        let end = body.checked_add(len).filter(|&e| e <= map.len()).ok_or_else(|| format!("record at byte {pos} runs past the end"))?;
        if op == OP_CHUNK {
            // start, end, uncompressed size (u64 each), crc (u32), compression, records
            let clen = u32::from_le_bytes(map[body + 28..body + 32].try_into().expect("4")) as usize;
            if clen != 0 {
                return Err(format!("chunk at byte {pos} is compressed: build reads frames.mcap as salsa label writes it"));
            }
            let rlen = u64_at(map, body + 32)? as usize;
            let mut r = body + 40;
            let rend = r + rlen;
            while r + 9 <= rend {
                let iop = map[r];
                let ilen = u64_at(map, r + 1)? as usize;
                let ib = r + 9;
                if iop == OP_MESSAGE && ilen >= 22 {
                    let ch = u16::from_le_bytes([map[ib], map[ib + 1]]);
                    if channels.contains(&ch) {
                        let seq = u32::from_le_bytes(map[ib + 2..ib + 6].try_into().expect("4"));
                        out.insert(seq, (ib + 22, ilen - 22));
                    }
                }
                r = ib + ilen;
            }
        }
        pos = end;
    }
    Ok(out)
}
