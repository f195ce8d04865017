//! `salsa serve`: datasets as zenoh queryables (key space in dataset_schema/SPEC.md,
//! "Serving"). Files are memory-mapped and found through their MCAP index; a reply copies
//! only the bytes it sends.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use dataset_schema::bundle::{FrameBundle, PairBundle};
use dataset_schema::people::PeopleLayout;
use dataset_schema::reader::PairEntry;
use dataset_schema::Dataset;

use crate::error::{SalsaError, SalsaResult};

fn bad(path: &Path, what: impl std::fmt::Display) -> SalsaError {
    SalsaError::Dataset { path: path.to_owned(), what: what.to_string() }
}

/// One thing a reply carries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Item {
    Pair(usize),
    Frame((String, u32)),
}

/// One served dataset: its files mapped, and where every frame and pair lies in them.
pub struct Served {
    pub name: String,
    ds: Dataset,
    /// A filter's `limit` when it gives none, and the most it may give (or a wildcard match).
    default_limit: usize,
    max_limit: usize,
}

impl Served {
    pub fn open(dataset: &Path, name: Option<&str>) -> SalsaResult<Self> {
        let name = match name {
            Some(n) => n.to_owned(),
            None => {
                dataset.file_stem().map(|s| s.to_string_lossy().into_owned()).ok_or_else(|| bad(dataset, "no folder name to serve it under; give --name"))?
            }
        };
        if name.is_empty() || name.contains(['/', '*', '$', '?', '#']) {
            return Err(bad(dataset, format!("{name:?} cannot be a key expression chunk; give --name")));
        }
        let defaults = crate::config::ServeConfig::default();
        Ok(Self { name, ds: Dataset::open(dataset)?, default_limit: defaults.default_limit, max_limit: defaults.max_limit })
    }

    pub fn with_limits(mut self, default_limit: usize, max_limit: usize) -> Self {
        (self.default_limit, self.max_limit) = (default_limit, max_limit.max(default_limit));
        self
    }

    pub fn pair_count(&self) -> usize {
        self.ds.pairs().len()
    }
    pub fn frame_count(&self) -> usize {
        self.ds.index().frames.len()
    }

    fn pair_bundle(&self, i: usize) -> Result<Vec<u8>, String> {
        let p = &self.ds.pairs()[i];
        let f = self.ds.frame_of(p);
        let (fmt, original) = self.ds.image(f).map_err(|e| e.to_string())?;
        let (patch_png, mask_png) = self.ds.pair_images(p).map_err(|e| e.to_string())?;
        Ok(PairBundle {
            pair: self.ds.pair_record_bytes(p).to_vec(),
            frame: self.ds.frame_record_bytes(f).to_vec(),
            original_format: fmt.to_owned(),
            original: original.to_vec(),
            patch_png: patch_png.to_vec(),
            mask_png: mask_png.to_vec(),
        }
        .encode())
    }

    fn frame_bundle(&self, key: &(String, u32)) -> Result<Vec<u8>, String> {
        let f = self.ds.frame(&key.0, key.1).ok_or_else(|| format!("no frame {} #{} in dataset {}", key.0, key.1, self.name))?;
        let (fmt, image) = self.ds.image(f).map_err(|e| e.to_string())?;
        // A reply carries people in the current layout whatever the dataset's format.
        let current;
        let people = match self.ds.index().people_layout {
            PeopleLayout::Typed => self.ds.people_bytes(f),
            PeopleLayout::Json => {
                current = self.ds.people(f).map_err(|e| e.to_string())?.map(|p| p.encode()).unwrap_or_default();
                &current
            }
        };
        Ok(FrameBundle {
            frame: self.ds.frame_record_bytes(f).to_vec(),
            image_format: fmt.to_owned(),
            image: image.to_vec(),
            obstacles: self.ds.obstacles_bytes(f).to_vec(),
            people: people.to_vec(),
        }
        .encode())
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
                let i = *self.ds.index().pair_by_id.get(id).ok_or_else(|| format!("no pair {id:?} in dataset {}", self.name))?;
                return Ok(vec![(key.to_owned(), Item::Pair(i))]);
            }
            if let Some(f) = rest.strip_prefix("frame/") {
                let (bag, index) = f.rsplit_once('/').ok_or_else(|| format!("{key}: expected salsa/{}/frame/<bag>/<index>", self.name))?;
                let index: u32 = index.parse().map_err(|_| format!("{key}: frame index {index:?} is not a number"))?;
                let key_ = (bag.to_owned(), index);
                if !self.ds.index().frames.contains_key(&key_) {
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
        for (i, p) in self.ds.pairs().iter().enumerate() {
            let k = format!("{prefix}pair/{}", p.record.pair.pair_id);
            if ke.intersects(&zenoh::key_expr::KeyExpr::try_from(k.as_str()).map_err(|e| e.to_string())?) {
                out.push((k, Item::Pair(i)));
            }
        }
        for key in self.ds.index().frames.keys() {
            let k = format!("{prefix}frame/{}/{}", key.0, key.1);
            if ke.intersects(&zenoh::key_expr::KeyExpr::try_from(k.as_str()).map_err(|e| e.to_string())?) {
                out.push((k, Item::Frame(key.clone())));
            }
        }
        if out.len() > self.max_limit {
            return Err(format!(
                "{key} matches {} pairs and frames, more than this server's maximum of {}; narrow it, or page salsa/{}/pairs with limit and offset",
                out.len(),
                self.max_limit,
                self.name
            ));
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
        let number = |k: &str| -> Result<Option<usize>, String> {
            want.get(k).map(|v| v.parse::<usize>().map_err(|_| format!("{k}={v:?} is not a number"))).transpose()
        };
        let (limit, offset) = (number("limit")?.unwrap_or(self.default_limit), number("offset")?.unwrap_or(0));
        if limit > self.max_limit {
            return Err(format!("limit={limit} is above this server's maximum of {}; page with offset", self.max_limit));
        }
        if let Some(k) = want.get("kind") {
            if !dataset_schema::definitions::PAIR_KINDS.contains(k) {
                return Err(format!("kind={k:?}: expected object, appearance or contrast"));
            }
        }
        if let Some(t) = want.get("tier") {
            if !["NORMAL", "SLOW_AVOID", "STOP", "unknown"].contains(t) {
                return Err(format!("tier={t:?}: expected NORMAL, SLOW_AVOID, STOP or unknown"));
            }
        }
        let matches = |p: &PairEntry| {
            let pair = &p.record.pair;
            want.get("kind").is_none_or(|k| pair.kind == *k)
                && want.get("category").is_none_or(|c| pair.category == *c)
                && want.get("attribute").is_none_or(|a| pair.attributes.iter().any(|x| x == a))
                && want.get("bag").is_none_or(|b| p.record.bag == *b)
                && want.get("tier").is_none_or(|t| self.ds.frame_of(p).record.tier.map_or("unknown", |x| x.as_str()) == *t)
        };
        let mut out = Vec::new();
        for (i, _) in self.ds.pairs().iter().enumerate().filter(|(_, p)| matches(p)).skip(offset) {
            if out.len() >= limit {
                break;
            }
            // On the query's own key: zenoh keeps only replies whose key matches the query's.
            // The pair id is the record's first field.
            out.push((format!("salsa/{}/pairs", self.name), Item::Pair(i)));
        }
        Ok(out)
    }
}

fn answer(ds: &Served, query: &zenoh::query::Query, items: Vec<(String, Item)>) {
    use zenoh::Wait;
    for (k, item) in items {
        let sent = match ds.payload(&item) {
            Ok(payload) => query.reply(k, payload).wait(),
            Err(why) => query.reply_err(why).wait(),
        };
        if sent.is_err() {
            break;
        }
    }
}

type Job = Box<dyn FnOnce() + Send>;

/// A fixed set of threads for streaming answers, fed through a bounded queue: however many
/// clients ask at once, the server runs `threads` answers and holds `queue` more.
pub struct StreamPool {
    queue: std::sync::mpsc::SyncSender<Job>,
    threads: Vec<std::thread::JoinHandle<()>>,
    pub overloaded: Arc<std::sync::atomic::AtomicU64>,
}

impl StreamPool {
    pub fn new(threads: usize, queue: usize) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Job>(queue);
        let rx = Arc::new(std::sync::Mutex::new(rx));
        let threads = (0..threads.max(1))
            .map(|i| {
                let rx = rx.clone();
                std::thread::Builder::new()
                    .name(format!("salsa-serve-{i}"))
                    .spawn(move || loop {
                        // The lock is held only to take the next job, not while it runs.
                        let job = match rx.lock() {
                            Ok(r) => r.recv(),
                            Err(_) => return,
                        };
                        match job {
                            Ok(job) => job(),
                            Err(_) => return, // the pool is gone
                        }
                    })
                    .expect("a serving thread")
            })
            .collect();
        Self { queue: tx, threads, overloaded: Arc::new(std::sync::atomic::AtomicU64::new(0)) }
    }

    /// Queues a job, or gives it back when the queue is full.
    pub fn submit(&self, job: Job) -> Result<(), Job> {
        self.queue.try_send(job).map_err(|e| match e {
            std::sync::mpsc::TrySendError::Full(j) | std::sync::mpsc::TrySendError::Disconnected(j) => j,
        })
    }

    pub fn thread_count(&self) -> usize {
        self.threads.len()
    }
}

/// Serves the datasets until Ctrl-C or SIGTERM, streaming answers on `pool`.
pub async fn serve(datasets: Vec<Arc<Served>>, config: zenoh::Config, pool: Arc<StreamPool>, ready: impl FnOnce(&str)) -> anyhow::Result<()> {
    use zenoh::Wait;
    let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let mut queryables = Vec::new();
    for ds in &datasets {
        let key = format!("salsa/{}/**", ds.name);
        let served = ds.clone();
        let pool = pool.clone();
        // A single pair or frame is answered at once, in zenoh's own thread (a copy of its
        // bytes and one reply); a longer answer streams from the pool, so that neither holds
        // up the other clients and a crowd of them cannot start a thread each.
        let q = session
            .declare_queryable(&key)
            .callback(move |query| {
                let params: Vec<(String, String)> = query.parameters().iter().map(|(k, v)| (k.to_owned(), v.to_owned())).collect();
                let key = query.key_expr().as_str().to_owned();
                match served.resolve(&key, &params) {
                    Ok(items) if items.len() <= 1 => answer(&served, &query, items),
                    Ok(items) => {
                        let ds = served.clone();
                        let shared = Arc::new(query);
                        let q = shared.clone();
                        if pool.submit(Box::new(move || answer(&ds, &q, items))).is_err() {
                            pool.overloaded.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let why = format!("server busy: {} streaming answers running and the queue full; try again later", pool.thread_count());
                            if let Err(e) = shared.reply_err(why).wait() {
                                eprintln!("salsa serve: replying to {key}: {e}");
                            }
                        }
                    }
                    Err(why) => {
                        if let Err(e) = query.reply_err(why).wait() {
                            eprintln!("salsa serve: replying to {key}: {e}");
                        }
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("queryable {key}: {e}"))?;
        queryables.push(q);
    }
    ready(&session.zid().to_string());
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    drop(queryables);
    if let Err(e) = session.close().await {
        eprintln!("salsa serve: closing the zenoh session: {e}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_pool_gives_the_job_back_instead_of_starting_a_thread() {
        let pool = StreamPool::new(1, 1);
        let (started_tx, started) = std::sync::mpsc::channel();
        let (release, release_rx) = std::sync::mpsc::channel::<()>();
        let release_rx = std::sync::Mutex::new(release_rx);
        assert!(pool
            .submit(Box::new(move || {
                started_tx.send(()).unwrap();
                release_rx.lock().unwrap().recv().unwrap();
            }))
            .is_ok());
        started.recv().unwrap(); // the one thread is busy...
        assert!(pool.submit(Box::new(|| {})).is_ok(), "...one job may wait...");
        assert!(pool.submit(Box::new(|| {})).is_err(), "...and the next is refused");
        release.send(()).unwrap();
        assert_eq!(pool.thread_count(), 1);
    }
}
