//! Work items from `frames.mcap`: every frame, in (bag, index) order, with its image left in
//! the mapped file until the item is sent.

use dataset_schema::names::{backend_parts, derive_seed, pair_id};
use dataset_schema::patch::PatchRect;
use dataset_schema::work::{CameraModel, WorkItem, WorkResult};
use dataset_schema::{Dataset, FrameRecord};

use crate::config::Config;
use crate::error::{SalsaError, SalsaResult};

#[derive(Debug, Clone)]
pub struct ItemSpec {
    pub bag: String,
    pub index: u32,
    pub stamp_ns: i64,
    pub frame: FrameRecord,
    camera: CameraModel,
}

impl ItemSpec {
    pub fn key(&self) -> (String, u32) {
        (self.bag.clone(), self.index)
    }
    pub fn item_id(&self) -> String {
        format!("{}/{}", self.bag, self.index)
    }
    /// The camera model the item carries (its profile's unless a calibration changed it).
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }
}

pub struct Frames {
    dataset: Dataset,
    pub items: Vec<ItemSpec>,
    /// `[build] pair_format = "1.1"`: each pair's patch must be the whole frame.
    pub whole_frame_patches: bool,
    /// The digest of the workers' identity this build expects (`salsa_workers.identity`):
    /// every result must name it among its backends, and so every pair id derives from it.
    pub worker_identity: Option<String>,
}

impl Frames {
    /// The frames of a labelled dataset, each with its robot profile's camera model.
    pub fn open(dataset: Dataset, config: &Config) -> SalsaResult<Self> {
        let err = |what: String| SalsaError::Dataset { path: dataset.frames_path().to_owned(), what };
        let robots: std::collections::BTreeMap<&str, &str> = dataset.metadata().bags.iter().map(|b| (b.name.as_str(), b.robot.as_str())).collect();
        let mut items = Vec::with_capacity(dataset.index().frames.len());
        for f in dataset.frames() {
            let frame = f.record.clone();
            let robot = robots.get(frame.bag.as_str()).ok_or_else(|| err(format!("bag {} is not in the metadata", frame.bag)))?;
            let p = config.profile(robot).ok_or_else(|| err(format!("unknown robot {robot}")))?;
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
            items.push(ItemSpec { bag: frame.bag.clone(), index: frame.index, stamp_ns: frame.stamp_ns, frame, camera });
        }
        // The dataset's frames come in (bag, index) order already; the assembly relies on it.
        debug_assert!(items.windows(2).all(|w| w[0].key() < w[1].key()));
        Ok(Self { dataset, items, whole_frame_patches: config.build.whole_frame_patches(), worker_identity: None })
    }

    /// Keeps only the items `keep` says (a first pass over some of the frames).
    pub fn retain(&mut self, keep: impl FnMut(&ItemSpec) -> bool) {
        self.items.retain(keep);
    }

    /// Gives every item of `bag` this camera model (a per-bag calibration's).
    pub fn set_camera(&mut self, bag: &str, camera: &CameraModel) {
        for it in self.items.iter_mut().filter(|it| it.bag == bag) {
            it.camera = camera.clone();
        }
    }

    /// The encoded work item of `items[i]`.
    pub fn work_item(&self, i: usize, dataset_seed: u64, options_json: &str) -> SalsaResult<Vec<u8>> {
        let it = &self.items[i];
        let (format, image) = self.image_of(i)?;
        let f = self.dataset.frame(&it.bag, it.index).expect("items are the dataset's frames");
        let obstacles = self.dataset.obstacles(f)?.unwrap_or_default();
        Ok(WorkItem {
            item_id: it.item_id(),
            bag: it.bag.clone(),
            frame_index: it.index,
            stamp_ns: it.stamp_ns,
            dataset_seed,
            waypoints: it.frame.waypoints,
            camera: it.camera.clone(),
            image_format: format.to_owned(),
            image: image.to_vec(),
            options_json: options_json.to_owned(),
            obstacles_x: obstacles.xs,
            obstacles_y: obstacles.ys,
        }
        .encode())
    }

    /// Checks a worker's result against what the orchestrator knows of the frame: each pair's
    /// id and seed are SPEC.md's derivation for this frame, this dataset seed and the
    /// backends the result names; no variant comes twice; a verified pair's patch lies inside
    /// the frame (is the whole frame, for a 1.1 build), and its image and mask are PNGs of the
    /// patch's size. A result that fails is malformed.
    pub fn check_result(&self, i: usize, r: &WorkResult, dataset_seed: u64) -> Result<(), String> {
        if r.pairs.is_empty() {
            return Ok(());
        }
        let it = &self.items[i];
        if let Some(want) = &self.worker_identity {
            let named =
                serde_json::from_str::<serde_json::Value>(&r.backends_json).ok().and_then(|b| Some(b.get("identity")?.get("version")?.as_str()?.to_owned()));
            if named.as_deref() != Some(want.as_str()) {
                return Err(format!("the result's worker identity is {named:?}, the build's {want}"));
            }
        }
        let parts = backend_parts(&r.backends_json).map_err(|e| e.to_string())?;
        let (_, jpeg) = self.image_of(i).map_err(|e| e.to_string())?;
        let size = crate::export::image_size(jpeg, "the frame's image")?;
        let mut variants = std::collections::BTreeSet::new();
        for p in &r.pairs {
            if !variants.insert(p.variant.as_str()) {
                return Err(format!("variant {:?} comes twice", p.variant));
            }
            let id = pair_id(&it.bag, it.index, it.stamp_ns, &p.variant, dataset_seed, &parts);
            if p.pair_id != id {
                return Err(format!("pair {:?} of variant {:?}: its id is {id} by SPEC.md", p.pair_id, p.variant));
            }
            let seed = derive_seed(dataset_seed, &it.bag, it.index, &p.variant);
            if p.seed != seed {
                return Err(format!("pair {id}: seed {} where SPEC.md gives {seed}", p.seed));
            }
            if p.verified {
                if p.patch == PatchRect::default() {
                    return Err(format!("pair {id} has no patch rectangle"));
                }
                if self.whole_frame_patches && !p.patch.is_whole(size) {
                    return Err(format!("pair {id}: patch {} where this build stores whole frames ({}x{})", p.patch, size.0, size.1));
                }
                for (what, png) in [("patch", &p.patch_png), ("mask", &p.mask_png)] {
                    let got = crate::export::image_size(png, &format!("pair {id} {what}"))?;
                    p.patch.check(size, got).map_err(|e| format!("pair {id} {what}: {e}"))?;
                }
            }
        }
        Ok(())
    }

    fn image_of(&self, i: usize) -> SalsaResult<(&str, &[u8])> {
        let it = &self.items[i];
        let f = self.dataset.frame(&it.bag, it.index).expect("items are the dataset's frames");
        Ok(self.dataset.image(f)?)
    }
}
