//! `salsa serve`: datasets as zenoh queryables (key space in dataset_schema/SPEC.md,
//! "Serving"). Files are memory-mapped and found through their MCAP index; a reply copies
//! only the bytes it sends.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use dataset_schema::bundle::{FrameBundle, PairBundle};
use dataset_schema::pairs::{PairRecord, TOPIC_PAIRS, TOPIC_PAIR_EDITED, TOPIC_PAIR_MASK, TOPIC_PEOPLE};
use dataset_schema::{CompressedImage, FrameRecord, TOPIC_CAMERA, TOPIC_FRAMES, TOPIC_OBSTACLES};

use crate::error::{SalsaError, SalsaResult};
use crate::mcap_index::{message_ranges, MessageAt};

fn bad(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

struct FrameEntry {
    record: (usize, usize),
    image: (usize, usize),
    obstacles: Option<(usize, usize)>,
    people: Option<(usize, usize)>,
    tier: &'static str,
}

/// One thing a reply carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Item {
    Pair(usize),
    Frame((String, u32)),
}

struct PairEntry {
    id: String,
    frame: (String, u32),
    kind: String,
    category: String,
    attributes: Vec<String>,
    record: (usize, usize),
    edited: (usize, usize),
    mask: (usize, usize),
}

/// One served dataset: its files mapped, and where every frame and pair lies in them.
pub struct Served {
    pub name: String,
    frames_map: memmap2::Mmap,
    pairs_map: Option<memmap2::Mmap>,
    frames: BTreeMap<(String, u32), FrameEntry>,
    pairs: Vec<PairEntry>,
    pair_by_id: BTreeMap<String, usize>,
}

fn map_file(path: &Path) -> SalsaResult<memmap2::Mmap> {
    let file = std::fs::File::open(path).map_err(|e| bad(path, e))?;
    // Read-only map of a finished dataset file, which nothing rewrites in place.
    #[allow(unsafe_code)]
    unsafe { memmap2::Mmap::map(&file) }.map_err(|e| bad(path, e))
}

fn by_sequence(list: Option<&Vec<MessageAt>>) -> BTreeMap<u32, (usize, usize)> {
    list.into_iter().flatten().map(|m| (m.sequence, m.data)).collect()
}

fn slice(map: &[u8], r: (usize, usize)) -> &[u8] {
    &map[r.0..r.0 + r.1]
}

impl Served {
    pub fn open(dataset: &Path, name: Option<&str>) -> SalsaResult<Self> {
        let name = match name {
            Some(n) => n.to_owned(),
            None => dataset.file_stem().map(|s| s.to_string_lossy().into_owned()).ok_or_else(|| bad(dataset, "no folder name to serve it under; give --name"))?,
        };
        if name.is_empty() || name.contains(['/', '*', '$', '?', '#']) {
            return Err(bad(dataset, format!("{name:?} cannot be a key expression chunk; give --name")));
        }
        let frames_path = dataset.join(crate::dataset::FRAMES_FILE);
        let frames_map = map_file(&frames_path)?;
        let at = message_ranges(&frames_path, &frames_map)?;
        let images = by_sequence(at.get(TOPIC_CAMERA));
        let obstacles = by_sequence(at.get(TOPIC_OBSTACLES));
        let mut frames = BTreeMap::new();
        for m in at.get(TOPIC_FRAMES).into_iter().flatten() {
            let rec = FrameRecord::decode(slice(&frames_map, m.data)).map_err(|e| bad(&frames_path, e))?;
            let image = *images.get(&m.sequence).ok_or_else(|| bad(&frames_path, format!("frame {} #{} has no image", rec.bag, rec.index)))?;
            let tier = rec.tier.map_or("unknown", |t| t.as_str());
            frames.insert((rec.bag.clone(), rec.index), FrameEntry { record: m.data, image, obstacles: obstacles.get(&m.sequence).copied(), people: None, tier });
        }
        let pairs_path = dataset.join(crate::build::assemble::PAIRS_FILE);
        let mut pairs = Vec::new();
        let pairs_map = if pairs_path.exists() { Some(map_file(&pairs_path)?) } else { None };
        if let Some(map) = &pairs_map {
            let at = message_ranges(&pairs_path, map)?;
            let edited = by_sequence(at.get(TOPIC_PAIR_EDITED));
            let masks = by_sequence(at.get(TOPIC_PAIR_MASK));
            for m in at.get(TOPIC_PEOPLE).into_iter().flatten() {
                let p = dataset_schema::pairs::FramePeople::decode(slice(map, m.data)).map_err(|e| bad(&pairs_path, e))?;
                if let Some(f) = frames.get_mut(&(p.bag.clone(), p.frame_index)) {
                    f.people = Some(m.data);
                }
            }
            let mut recs: Vec<&MessageAt> = at.get(TOPIC_PAIRS).into_iter().flatten().collect();
            recs.sort_by_key(|m| m.sequence);
            for m in recs {
                let rec = PairRecord::decode(slice(map, m.data)).map_err(|e| bad(&pairs_path, e))?;
                let missing = |what: &str| bad(&pairs_path, format!("pair {} has no {what}", rec.pair.pair_id));
                pairs.push(PairEntry {
                    id: rec.pair.pair_id.clone(),
                    frame: (rec.bag.clone(), rec.frame_index),
                    kind: rec.pair.kind.clone(),
                    category: rec.pair.category.clone(),
                    attributes: rec.pair.attributes.clone(),
                    record: m.data,
                    edited: *edited.get(&m.sequence).ok_or_else(|| missing("edited image"))?,
                    mask: *masks.get(&m.sequence).ok_or_else(|| missing("mask"))?,
                });
            }
        }
        let pair_by_id = pairs.iter().enumerate().map(|(i, p)| (p.id.clone(), i)).collect();
        Ok(Self { name, frames_map, pairs_map, frames, pairs, pair_by_id })
    }

    pub fn pair_count(&self) -> usize {
        self.pairs.len()
    }
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    fn image_data(&self, r: (usize, usize)) -> Result<(&str, &[u8]), String> {
        let img = CompressedImage::decode(slice(&self.frames_map, r)).map_err(|e| e.to_string())?;
        Ok((img.format, img.data))
    }

    fn pair_bundle(&self, i: usize) -> Result<Vec<u8>, String> {
        let p = &self.pairs[i];
        let map = self.pairs_map.as_ref().expect("pairs exist only with their file");
        let f = self.frames.get(&p.frame).ok_or_else(|| format!("pair {}: its frame {} #{} is not in frames.mcap", p.id, p.frame.0, p.frame.1))?;
        let (fmt, original) = self.image_data(f.image)?;
        let png = |r| CompressedImage::decode(slice(map, r)).map(|i| i.data).map_err(|e| e.to_string());
        Ok(PairBundle { pair: slice(map, p.record), frame: slice(&self.frames_map, f.record), original_format: fmt, original, edited_png: png(p.edited)?, mask_png: png(p.mask)? }.encode())
    }

    fn frame_bundle(&self, key: &(String, u32)) -> Result<Vec<u8>, String> {
        let f = self.frames.get(key).ok_or_else(|| format!("no frame {} #{} in dataset {}", key.0, key.1, self.name))?;
        let (fmt, image) = self.image_data(f.image)?;
        let people = match (f.people, &self.pairs_map) {
            (Some(r), Some(map)) => slice(map, r),
            _ => &[],
        };
        Ok(FrameBundle { frame: slice(&self.frames_map, f.record), image_format: fmt, image, obstacles: f.obstacles.map_or(&[][..], |r| slice(&self.frames_map, r)), people }.encode())
    }

    /// The payload of one reply.
    pub fn payload(&self, item: &Item) -> Result<Vec<u8>, String> {
        match item {
            Item::Pair(i) => self.pair_bundle(*i),
            Item::Frame(key) => self.frame_bundle(key),
        }
    }

    /// What one query asks for: (reply key, item) for each match, in dataset order, or the
    /// error to reply. Payloads are made one at a time as they are sent.
    pub fn resolve(&self, key: &str, parameters: &[(String, String)]) -> Result<Vec<(String, Item)>, String> {
        let prefix = format!("salsa/{}/", self.name);
        let ke = zenoh::key_expr::KeyExpr::try_from(key.to_owned()).map_err(|e| format!("bad key expression {key:?}: {e}"))?;
        let concrete = !key.contains('*') && !key.contains('$');
        let mut out = Vec::new();
        if let Some(rest) = key.strip_prefix(&prefix).filter(|_| concrete) {
            if rest == "pairs" {
                return self.filtered(parameters);
            }
            if !parameters.is_empty() {
                return Err(format!("{key}: parameters are taken by salsa/{}/pairs only", self.name));
            }
            if let Some(id) = rest.strip_prefix("pair/") {
                let i = *self.pair_by_id.get(id).ok_or_else(|| format!("no pair {id:?} in dataset {}", self.name))?;
                return Ok(vec![(key.to_owned(), Item::Pair(i))]);
            }
            if let Some(f) = rest.strip_prefix("frame/") {
                let (bag, index) = f.rsplit_once('/').ok_or_else(|| format!("{key}: expected salsa/{}/frame/<bag>/<index>", self.name))?;
                let index: u32 = index.parse().map_err(|_| format!("{key}: frame index {index:?} is not a number"))?;
                let key_ = (bag.to_owned(), index);
                if !self.frames.contains_key(&key_) {
                    return Err(format!("no frame {bag} #{index} in dataset {}", self.name));
                }
                return Ok(vec![(key.to_owned(), Item::Frame(key_))]);
            }
            return Err(format!("{key}: expected salsa/{n}/pair/<pair_id>, salsa/{n}/frame/<bag>/<index> or salsa/{n}/pairs", n = self.name));
        }
        // A wildcard: every pair and frame whose key it matches.
        if !parameters.is_empty() {
            return Err(format!("{key}: parameters are taken by salsa/{}/pairs only", self.name));
        }
        for (i, p) in self.pairs.iter().enumerate() {
            let k = format!("{prefix}pair/{}", p.id);
            if ke.intersects(&zenoh::key_expr::KeyExpr::try_from(k.as_str()).map_err(|e| e.to_string())?) {
                out.push((k, Item::Pair(i)));
            }
        }
        for key in self.frames.keys() {
            let k = format!("{prefix}frame/{}/{}", key.0, key.1);
            if ke.intersects(&zenoh::key_expr::KeyExpr::try_from(k.as_str()).map_err(|e| e.to_string())?) {
                out.push((k, Item::Frame(key.clone())));
            }
        }
        Ok(out)
    }

    fn filtered(&self, parameters: &[(String, String)]) -> Result<Vec<(String, Item)>, String> {
        let mut want: BTreeMap<&str, &str> = BTreeMap::new();
        for (k, v) in parameters {
            if !["kind", "category", "attribute", "tier", "bag", "limit", "offset"].contains(&k.as_str()) {
                return Err(format!("unknown parameter {k:?}: expected kind, category, attribute, tier, bag, limit or offset"));
            }
            want.insert(k, v);
        }
        let number = |k: &str| -> Result<Option<usize>, String> { want.get(k).map(|v| v.parse::<usize>().map_err(|_| format!("{k}={v:?} is not a number"))).transpose() };
        let (limit, offset) = (number("limit")?, number("offset")?.unwrap_or(0));
        if let Some(k) = want.get("kind") {
            if !["object", "appearance", "contrast"].contains(k) {
                return Err(format!("kind={k:?}: expected object, appearance or contrast"));
            }
        }
        if let Some(t) = want.get("tier") {
            if !["NORMAL", "SLOW_AVOID", "STOP", "unknown"].contains(t) {
                return Err(format!("tier={t:?}: expected NORMAL, SLOW_AVOID, STOP or unknown"));
            }
        }
        let matches = |p: &PairEntry| {
            want.get("kind").is_none_or(|k| p.kind == *k)
                && want.get("category").is_none_or(|c| p.category == *c)
                && want.get("attribute").is_none_or(|a| p.attributes.iter().any(|x| x == a))
                && want.get("bag").is_none_or(|b| p.frame.0 == *b)
                && want.get("tier").is_none_or(|t| self.frames.get(&p.frame).is_some_and(|f| f.tier == *t))
        };
        let mut out = Vec::new();
        for (i, _) in self.pairs.iter().enumerate().filter(|(_, p)| matches(p)).skip(offset) {
            if limit.is_some_and(|l| out.len() >= l) {
                break;
            }
            // On the query's own key: zenoh keeps only replies whose key matches the query's.
            // The pair id is the record's first field.
            out.push((format!("salsa/{}/pairs", self.name), Item::Pair(i)));
        }
        Ok(out)
    }
}

/// Serves the datasets until Ctrl-C or SIGTERM.
pub async fn serve(datasets: Vec<Arc<Served>>, config: zenoh::Config, ready: impl FnOnce(&str)) -> anyhow::Result<()> {
    let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let mut queryables = Vec::new();
    for ds in &datasets {
        let key = format!("salsa/{}/**", ds.name);
        let q = session.declare_queryable(&key).await.map_err(|e| anyhow::anyhow!("queryable {key}: {e}"))?;
        queryables.push((ds.clone(), q));
    }
    ready(&session.zid().to_string());
    let mut tasks = tokio::task::JoinSet::new();
    for (ds, q) in queryables {
        tasks.spawn(async move {
            while let Ok(query) = q.recv_async().await {
                let ds = ds.clone();
                // Each query on its own task: many clients at once, a large answer streams
                // without holding up the others.
                tokio::spawn(async move {
                    let params: Vec<(String, String)> = query.parameters().iter().map(|(k, v)| (k.to_owned(), v.to_owned())).collect();
                    let key = query.key_expr().as_str().to_owned();
                    match ds.resolve(&key, &params) {
                        Ok(items) => {
                            for (k, item) in items {
                                let sent = match ds.payload(&item) {
                                    Ok(payload) => query.reply(k, payload).await,
                                    Err(why) => query.reply_err(why).await,
                                };
                                if sent.is_err() {
                                    break;
                                }
                            }
                        }
                        Err(why) => {
                            let _ = query.reply_err(why).await;
                        }
                    }
                });
            }
        });
    }
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    tasks.abort_all();
    let _ = session.close().await;
    Ok(())
}

