//! Random access to a dataset's frames and pairs: where every record and image lies in the
//! two files, from their MCAP indexes (src/index.rs), with the small records decoded. Used by
//! `salsa serve` and by the Python reader (salsa_workers._codec.Dataset). No I/O: it works on
//! the files' bytes, which callers memory-map.

use std::collections::BTreeMap;

use crate::index::{message_ranges, MessageAt};
use crate::pairs::{PairRecord, TOPIC_PAIRS, TOPIC_PAIR_EDITED, TOPIC_PAIR_MASK, TOPIC_PEOPLE};
use crate::{CompressedImage, FrameRecord, TOPIC_CAMERA, TOPIC_FRAMES, TOPIC_OBSTACLES};

/// A byte range (start, length) of a file.
pub type Range = (usize, usize);

pub struct FrameEntry {
    pub record: FrameRecord,
    pub record_at: Range,
    pub image_at: Range,
    pub obstacles_at: Option<Range>,
    pub people_at: Option<Range>,
}

pub struct PairEntry {
    pub record: PairRecord,
    pub record_at: Range,
    pub edited_at: Range,
    pub mask_at: Range,
}

pub struct DatasetIndex {
    pub frames: BTreeMap<(String, u32), FrameEntry>,
    /// In file order: frames by (bag, index), each frame's pairs in variant order.
    pub pairs: Vec<PairEntry>,
    pub pair_by_id: BTreeMap<String, usize>,
}

fn by_sequence(list: Option<&Vec<MessageAt>>) -> BTreeMap<u32, Range> {
    list.into_iter().flatten().map(|m| (m.sequence, m.data)).collect()
}

pub fn slice(map: &[u8], r: Range) -> &[u8] {
    &map[r.0..r.0 + r.1]
}

/// The data of a stored `sensor_msgs/CompressedImage` (JPEG or PNG bytes) and its format.
pub fn image_data(map: &[u8], r: Range) -> Result<(&str, &[u8]), String> {
    let img = CompressedImage::decode(slice(map, r)).map_err(|e| e.to_string())?;
    Ok((img.format, img.data))
}

impl DatasetIndex {
    /// From the bytes of frames.mcap and, for a built dataset, pairs.mcap. Errors say which
    /// file and what.
    pub fn build(frames_mcap: &[u8], pairs_mcap: Option<&[u8]>) -> Result<Self, String> {
        let at = message_ranges(frames_mcap).map_err(|e| format!("frames.mcap: {e}"))?;
        let images = by_sequence(at.get(TOPIC_CAMERA));
        let obstacles = by_sequence(at.get(TOPIC_OBSTACLES));
        let mut frames = BTreeMap::new();
        for m in at.get(TOPIC_FRAMES).into_iter().flatten() {
            let record = FrameRecord::decode(slice(frames_mcap, m.data)).map_err(|e| format!("frames.mcap: {e}"))?;
            let image_at = *images.get(&m.sequence).ok_or_else(|| format!("frames.mcap: frame {} #{} has no image", record.bag, record.index))?;
            let key = (record.bag.clone(), record.index);
            frames.insert(key, FrameEntry { record, record_at: m.data, image_at, obstacles_at: obstacles.get(&m.sequence).copied(), people_at: None });
        }
        let mut pairs = Vec::new();
        if let Some(map) = pairs_mcap {
            let at = message_ranges(map).map_err(|e| format!("pairs.mcap: {e}"))?;
            let edited = by_sequence(at.get(TOPIC_PAIR_EDITED));
            let masks = by_sequence(at.get(TOPIC_PAIR_MASK));
            for m in at.get(TOPIC_PEOPLE).into_iter().flatten() {
                let p = crate::pairs::FramePeople::decode(slice(map, m.data)).map_err(|e| format!("pairs.mcap: {e}"))?;
                if let Some(f) = frames.get_mut(&(p.bag.clone(), p.frame_index)) {
                    f.people_at = Some(m.data);
                }
            }
            let mut recs: Vec<&MessageAt> = at.get(TOPIC_PAIRS).into_iter().flatten().collect();
            recs.sort_by_key(|m| m.sequence);
            for m in recs {
                let record = PairRecord::decode(slice(map, m.data)).map_err(|e| format!("pairs.mcap: {e}"))?;
                let missing = |what: &str| format!("pairs.mcap: pair {} has no {what}", record.pair.pair_id);
                let edited_at = *edited.get(&m.sequence).ok_or_else(|| missing("edited image"))?;
                let mask_at = *masks.get(&m.sequence).ok_or_else(|| missing("mask"))?;
                if !frames.contains_key(&(record.bag.clone(), record.frame_index)) {
                    return Err(format!("pairs.mcap: pair {} is of frame {} #{}, which frames.mcap does not have", record.pair.pair_id, record.bag, record.frame_index));
                }
                pairs.push(PairEntry { record, record_at: m.data, edited_at, mask_at });
            }
        }
        let pair_by_id = pairs.iter().enumerate().map(|(i, p)| (p.record.pair.pair_id.clone(), i)).collect();
        Ok(Self { frames, pairs, pair_by_id })
    }

    pub fn frame_of(&self, pair: &PairEntry) -> &FrameEntry {
        &self.frames[&(pair.record.bag.clone(), pair.record.frame_index)]
    }
}
