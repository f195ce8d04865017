//! Work items from `frames.mcap`: every frame, in (bag, index) order, with its image left in
//! the mapped file until the item is sent.

use dataset_schema::names::{backend_parts, derive_seed, pair_id};
use dataset_schema::patch::PatchRect;
use dataset_schema::work::{CameraModel, NearbyImage, WorkItem, WorkResult};
use dataset_schema::Dataset;

use crate::config::{Config, Robots};
use crate::error::{SalsaError, SalsaResult};

/// One work item: a frame of the dataset, named by its key (the frame's record stays in the
/// dataset's index), and its camera model, shared by the items of a bag. A build holds one of
/// these per frame, so it stays small.
#[derive(Debug, Clone)]
pub struct ItemSpec {
    pub bag: String,
    pub index: u32,
    pub stamp_ns: i64,
    camera: std::sync::Arc<CameraModel>,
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

/// Degrees beyond the image's edges that points in view keep: a box at the edge of the image
/// looks along the edge, and a point on it stays.
pub const VIEW_MARGIN_DEG: f64 = 5.0;

/// The points (base_link, m) whose bearing from the camera lies within its horizontal field
/// of view, widened by [`VIEW_MARGIN_DEG`] each side; bearings need only the camera's
/// position and yaw, as the workers' LiDAR search does.
pub fn in_view(camera: &CameraModel, xs: &[f32], ys: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let margin = VIEW_MARGIN_DEG.to_radians();
    let left = (camera.cx / camera.fx).atan() + margin;
    let right = -((camera.width as f64 - camera.cx) / camera.fx).atan() - margin;
    let yaw = camera.mount_rpy[2];
    let bearing_in_view = |dx: f64, dy: f64| (right..=left).contains(&crate::geometry::wrap_angle(dy.atan2(dx) - yaw));
    // Most points are far from the view's two edges, where which side they lie on is the
    // sign of a cross product, with no atan2: the bearing itself decides only the points
    // within a hair of an edge, so the points kept are the bearing's, to the last one. A
    // view of half a turn or more is not a wedge, and every point takes its bearing.
    let wedge = left - right < std::f64::consts::PI;
    let (l, r) = ((left + yaw).sin_cos(), (right + yaw).sin_cos());
    let (mut out_x, mut out_y) = (Vec::new(), Vec::new());
    for (&x, &y) in xs.iter().zip(ys) {
        let (dx, dy) = (x as f64 - camera.mount_xyz[0], y as f64 - camera.mount_xyz[1]);
        let keep = if wedge {
            // Left of the right edge, right of the left edge: sines of the angles to them.
            let (past_right, before_left) = (r.1 * dy - r.0 * dx, dx * l.0 - dy * l.1);
            let clear = EDGE_SINE * (dx.abs() + dy.abs());
            if past_right > clear && before_left > clear {
                true
            } else if past_right < -clear || before_left < -clear {
                false
            } else {
                bearing_in_view(dx, dy)
            }
        } else {
            bearing_in_view(dx, dy)
        };
        if keep {
            out_x.push(x);
            out_y.push(y);
        }
    }
    (out_x, out_y)
}

/// How far (the sine of the angle) a point must lie from an edge of the view for the sign of
/// a cross product to decide its side: far above the rounding of atan2 and of the edges'
/// own sines and cosines (about 1e-16).
const EDGE_SINE: f64 = 1e-9;

/// The camera model for images of `size`: the model itself at its own size, scaled where
/// only the resolution differs (the same aspect ratio within 1%), and an error otherwise,
/// since stretching a pinhole model unevenly makes every distance wrong.
pub fn fitted(camera: CameraModel, size: (u32, u32), robot: &str) -> Result<CameraModel, String> {
    let (w, h) = size;
    if (w, h) == (camera.width, camera.height) {
        return Ok(camera);
    }
    let (sx, sy) = (w as f64 / camera.width as f64, h as f64 / camera.height as f64);
    if w == 0 || h == 0 || (sx / sy - 1.0).abs() > 0.01 {
        return Err(format!(
            "the image is {w}x{h} and the {robot} profile's camera model is {}x{}: their aspect ratios differ, so no scaling of the model \
             fits; give the camera's own intrinsics for this size ([robot.{robot}.camera] in the config)",
            camera.width, camera.height
        ));
    }
    Ok(camera.scaled(w, h))
}

pub struct Frames {
    dataset: Dataset,
    pub items: Vec<ItemSpec>,
    /// `[build] pair_format = "1.1"`: each pair's patch must be the whole frame.
    pub whole_frame_patches: bool,
    /// The digest of the workers' identity this build expects (`salsa_workers.identity`):
    /// every result must name it among its backends, and so every pair id derives from it.
    pub worker_identity: Option<String>,
    /// Every frame of each bag as (stamp, index), in time order: where nearby frames are found.
    stamps: std::collections::BTreeMap<String, Vec<(i64, u32)>>,
    nearby_frames: usize,
    nearby_ns: i64,
}

/// The frames of `stamps` (one bag's, in time order) that a work item at `at` carries: for
/// each of `count` targets spread evenly over `[-window, window]` around it (nearest first,
/// earlier before later: -w/k, +w/k, -2w/k, ...), the frame nearest the target within the
/// window that is neither the item's own nor taken already; returned in time order.
pub fn nearby_choice(stamps: &[(i64, u32)], at: i64, count: usize, window: i64) -> Vec<(i64, u32)> {
    let steps = count.div_ceil(2) as i64;
    let mut chosen: Vec<(i64, u32)> = Vec::with_capacity(count);
    if steps == 0 || window <= 0 {
        return chosen;
    }
    let lo = stamps.partition_point(|&(t, _)| t < at - window);
    let hi = stamps.partition_point(|&(t, _)| t <= at + window);
    let candidates = &stamps[lo..hi];
    for j in 0..count as i64 {
        let k = j / 2 + 1;
        let target = at + if j % 2 == 0 { -1 } else { 1 } * window * k / steps;
        let best = candidates.iter().filter(|c| c.0 != at && !chosen.contains(c)).min_by_key(|c| ((c.0 - target).abs(), c.0));
        if let Some(&c) = best {
            chosen.push(c);
        }
    }
    chosen.sort_unstable();
    chosen
}

impl Frames {
    /// The frames of a labelled dataset, each with its robot profile's camera model.
    pub fn open(dataset: Dataset, config: &Config) -> SalsaResult<Self> {
        let err = |what: String| SalsaError::Dataset { path: dataset.frames_path().to_owned(), what };
        let robots: std::collections::BTreeMap<&str, &str> = dataset.metadata().bags.iter().map(|b| (b.name.as_str(), b.robot.as_str())).collect();
        let infos: std::collections::BTreeMap<&str, &dataset_schema::metadata::CameraInfo> =
            dataset.metadata().bags.iter().filter_map(|b| Some((b.name.as_str(), b.camera_info.as_ref()?))).collect();
        let mut items = Vec::with_capacity(dataset.index().frames.len());
        // The embedded profiles, parsed once: what a camera model shares with them is assumed.
        let assumed_profiles = Robots::default();
        // One camera model per bag, shared by its items.
        let mut cameras: std::collections::BTreeMap<String, std::sync::Arc<CameraModel>> = std::collections::BTreeMap::new();
        for f in dataset.frames() {
            let frame = &f.record;
            if let Some(camera) = cameras.get(&frame.bag) {
                items.push(ItemSpec { bag: frame.bag.clone(), index: frame.index, stamp_ns: frame.stamp_ns, camera: camera.clone() });
                continue;
            }
            let robot = robots.get(frame.bag.as_str()).ok_or_else(|| err(format!("bag {} is not in the metadata", frame.bag)))?;
            let p = config.profile(robot).ok_or_else(|| err(format!("unknown robot {robot}")))?;
            let c = &p.camera;
            // The bag's own intrinsics where it records them; the profile's mount either way.
            // What is the embedded profile's is an assumption (SCAND publishes no camera
            // model); what the user's config changed, the user vouches for.
            let assumed = assumed_profiles.profile(robot).map(|a| &a.camera);
            let mount_source = if assumed.is_some_and(|a| a.mount == c.mount) { "profile" } else { "config" };
            let camera = match infos.get(frame.bag.as_str()) {
                Some(i) => {
                    CameraModel { width: i.width, height: i.height, fx: i.fx, fy: i.fy, cx: i.cx, cy: i.cy, ..p.camera_model("camera_info", mount_source) }
                }
                None => {
                    let same = assumed.is_some_and(|a| (a.width, a.height, a.fx, a.fy, a.cx, a.cy) == (c.width, c.height, c.fx, c.fy, c.cx, c.cy));
                    p.camera_model(if same { "profile" } else { "config" }, mount_source)
                }
            };
            let (_, image) = dataset.image(f)?;
            let what = format!("bag {}, topic {}, frame {}", frame.bag, frame.camera_topic, frame.index);
            let size = crate::export::image_size(image, &what).map_err(err)?;
            let camera = std::sync::Arc::new(fitted(camera, size, robot).map_err(|e| err(format!("{what}: {e}")))?);
            cameras.insert(frame.bag.clone(), camera.clone());
            items.push(ItemSpec { bag: frame.bag.clone(), index: frame.index, stamp_ns: frame.stamp_ns, camera });
        }
        // The dataset's frames come in (bag, index) order already; the assembly relies on it.
        debug_assert!(items.windows(2).all(|w| w[0].key() < w[1].key()));
        let mut stamps: std::collections::BTreeMap<String, Vec<(i64, u32)>> = std::collections::BTreeMap::new();
        for f in dataset.frames() {
            stamps.entry(f.record.bag.clone()).or_default().push((f.record.stamp_ns, f.record.index));
        }
        for v in stamps.values_mut() {
            v.sort_unstable();
        }
        Ok(Self {
            dataset,
            items,
            whole_frame_patches: config.build.whole_frame_patches(),
            worker_identity: None,
            stamps,
            nearby_frames: config.build.nearby_frames,
            nearby_ns: (config.build.nearby_seconds * 1e9).round() as i64,
        })
    }

    /// Keeps only the items `keep` says (a first pass over some of the frames).
    pub fn retain(&mut self, keep: impl FnMut(&ItemSpec) -> bool) {
        self.items.retain(keep);
    }

    /// Gives every item of `bag` this camera model (a per-bag calibration's).
    pub fn set_camera(&mut self, bag: &str, camera: &CameraModel) {
        let camera = std::sync::Arc::new(camera.clone());
        for it in self.items.iter_mut().filter(|it| it.bag == bag) {
            it.camera = camera.clone();
        }
    }

    /// The encoded work item of `items[i]`: its LiDAR points are the frame's stored ones in
    /// the camera's horizontal field of view (SPEC.md, "Work protocol"), the only ones a
    /// person's box can look along.
    pub fn work_item(&self, i: usize, dataset_seed: u64, options_json: &str) -> SalsaResult<Vec<u8>> {
        let it = &self.items[i];
        let (format, image) = self.image_of(i)?;
        let f = self.dataset.frame(&it.bag, it.index).expect("items are the dataset's frames");
        let obstacles = self.dataset.obstacles(f)?.unwrap_or_default();
        let (obstacles_x, obstacles_y) = in_view(&it.camera, &obstacles.x, &obstacles.y);
        // The nearby frames' stamps and formats only: a worker asks for their bytes
        // (`nearby_image`) when it removes someone, which most frames never need.
        let mut nearby = Vec::new();
        for (stamp_ns, index) in self.nearby_of(&it.bag, it.stamp_ns) {
            let n = self.dataset.frame(&it.bag, index).expect("the stamps are the dataset's frames");
            let (format, _) = self.dataset.image(n)?;
            nearby.push(NearbyImage { stamp_ns, image_format: format.to_owned(), image: Vec::new() });
        }
        Ok(WorkItem {
            item_id: it.item_id(),
            bag: it.bag.clone(),
            frame_index: it.index,
            stamp_ns: it.stamp_ns,
            dataset_seed,
            waypoints: f.record.waypoints,
            camera: (*it.camera).clone(),
            image_format: format.to_owned(),
            image: image.to_vec(),
            options_json: options_json.to_owned(),
            obstacles_x,
            obstacles_y,
            nearby,
        }
        .encode())
    }

    /// The nearby frames (stamp, index) of a frame of `bag` at `stamp_ns`, in time order.
    fn nearby_of(&self, bag: &str, stamp_ns: i64) -> Vec<(i64, u32)> {
        let bag_stamps = self.stamps.get(bag).map_or(&[][..], Vec::as_slice);
        nearby_choice(bag_stamps, stamp_ns, self.nearby_frames, self.nearby_ns)
    }

    /// The `k`-th nearby frame of the work item `<bag>/<frame index>` (`request`, SPEC.md,
    /// "Work protocol"): its bytes as stored. An error names what is not there.
    pub fn nearby_image(&self, request: &str) -> Result<&[u8], String> {
        let parse = || {
            let mut parts = request.rsplitn(3, '/');
            let (k, index, bag) = (parts.next()?, parts.next()?, parts.next()?);
            Some((bag, dataset_schema::names::parse_frame_index(index).ok()?, k.parse::<usize>().ok()?))
        };
        let (bag, index, k) = parse().ok_or_else(|| format!("nearby frame request {request:?}: not <bag>/<frame index>/<k>"))?;
        let frame = self.dataset.frame(bag, index).ok_or_else(|| format!("nearby frame request {request:?}: no frame {index} of bag {bag} in this build"))?;
        let nearby = self.nearby_of(bag, frame.record.stamp_ns);
        let &(_, at) = nearby.get(k).ok_or_else(|| format!("nearby frame request {request:?}: the item has {} nearby frames", nearby.len()))?;
        let n = self.dataset.frame(bag, at).expect("the stamps are the dataset's frames");
        Ok(self.dataset.image(n).map_err(|e| format!("nearby frame request {request:?}: {e}"))?.1)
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

    /// See `Dataset::release_resident_after`.
    pub fn release_resident_after(&self, reads_done: u64) {
        self.dataset.release_resident_after(reads_done);
    }

    fn image_of(&self, i: usize) -> SalsaResult<(&str, &[u8])> {
        let it = &self.items[i];
        let f = self.dataset.frame(&it.bag, it.index).expect("items are the dataset's frames");
        Ok(self.dataset.image(f)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraModel {
        CameraModel {
            width: 1280,
            height: 720,
            fx: 640.0,
            fy: 640.0,
            cx: 640.0,
            cy: 360.0,
            mount_xyz: [0.2, 0.0, 0.5],
            mount_rpy: [0.0, 0.0, 0.0],
            base_height_m: 0.06,
            intrinsics_source: "profile".into(),
            mount_source: "profile".into(),
        }
    }

    #[test]
    fn nearby_frames_spread_over_the_window_and_stay_inside_it() {
        const S: i64 = 1_000_000_000;
        // A bag at 3 Hz for 10 s, frame k at k/3 s.
        let stamps: Vec<(i64, u32)> = (0..30).map(|k| (k as i64 * S / 3, k)).collect();
        let at = stamps[15].0; // 5 s
        let idx = |v: Vec<(i64, u32)>| v.into_iter().map(|(_, i)| i).collect::<Vec<_>>();
        // Targets 4, 6, 3 and 7 s: frames 12, 18, 9 and 21, in time order.
        assert_eq!(idx(nearby_choice(&stamps, at, 4, 2 * S)), vec![9, 12, 18, 21]);
        // Near the bag's start the window holds fewer frames: never one outside it.
        let early = nearby_choice(&stamps, stamps[1].0, 4, 2 * S);
        assert_eq!(idx(early.clone()), vec![0, 2, 4, 7]);
        assert!(early.iter().all(|&(t, _)| (t - stamps[1].0).abs() <= 2 * S));
        // More frames than the window holds: each at most once, the item's own never.
        let all = idx(nearby_choice(&stamps, at, 32, S / 2));
        assert_eq!(all, vec![14, 16]);
        assert!(nearby_choice(&stamps, at, 0, 2 * S).is_empty() && nearby_choice(&stamps, at, 4, 0).is_empty());
    }

    #[test]
    fn points_in_view_are_those_within_the_image_s_bearings_and_the_margin() {
        // Half the field of view: atan(640 / 640) = 45 degrees, and 5 more.
        let at = |deg: f64, r: f64| ((0.2 + r * deg.to_radians().cos()) as f32, (r * deg.to_radians().sin()) as f32);
        let pts = [at(0.0, 15.0), at(44.0, 18.0), at(49.0, 3.0), at(-49.5, 12.0), at(51.0, 5.0), at(-60.0, 5.0), at(180.0, 2.0)];
        let (xs, ys): (Vec<f32>, Vec<f32>) = pts.iter().copied().unzip();
        let (kx, ky) = in_view(&camera(), &xs, &ys);
        assert_eq!(kx, xs[..4].to_vec());
        assert_eq!(ky, ys[..4].to_vec());
        // A camera looking left keeps the points to the left.
        let left = CameraModel { mount_rpy: [0.0, 0.0, 90f64.to_radians()], ..camera() };
        let (kx, _) = in_view(&left, &[0.2, 0.2, 5.0], &[5.0, -5.0, 0.0]);
        assert_eq!(kx, vec![0.2]);
    }

    #[test]
    fn points_in_view_are_the_bearing_s_to_the_last_one() {
        // The wedge test against the bearings themselves, on points all round and on the
        // edges, for cameras looking every way, narrow to wider than half a turn.
        let mut seed = 7u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for (fx, yaw_deg) in [(640.0, 0.0), (640.0, 90.0), (300.0, -170.0), (1000.0, 179.9), (200.0, 45.0), (50.0, 0.0)] {
            let cam = CameraModel { fx, mount_xyz: [0.3, -0.1, 0.5], mount_rpy: [0.0, 0.0, f64::to_radians(yaw_deg)], ..camera() };
            let margin = VIEW_MARGIN_DEG.to_radians();
            let edges = [(cam.cx / cam.fx).atan() + margin, -((cam.width as f64 - cam.cx) / cam.fx).atan() - margin];
            let (mut xs, mut ys) = (Vec::new(), Vec::new());
            for k in 0..4000 {
                let bearing = if k % 4 == 0 { edges[k / 4 % 2] + (next() - 0.5) * 1e-12 } else { (next() - 0.5) * 2.0 * std::f64::consts::PI };
                let (range, a) = (0.1 + 30.0 * next(), bearing + cam.mount_rpy[2]);
                xs.push((cam.mount_xyz[0] + range * a.cos()) as f32);
                ys.push((cam.mount_xyz[1] + range * a.sin()) as f32);
            }
            let (kx, ky) = in_view(&cam, &xs, &ys);
            let (mut wx, mut wy) = (Vec::new(), Vec::new());
            for (&x, &y) in xs.iter().zip(&ys) {
                let b = crate::geometry::wrap_angle((y as f64 - cam.mount_xyz[1]).atan2(x as f64 - cam.mount_xyz[0]) - cam.mount_rpy[2]);
                if (edges[1]..=edges[0]).contains(&b) {
                    wx.push(x);
                    wy.push(y);
                }
            }
            assert!(!wx.is_empty() && wx.len() < xs.len(), "fx {fx}: {} of {}", wx.len(), xs.len());
            assert_eq!((kx, ky), (wx, wy), "fx {fx}, yaw {yaw_deg}");
        }
    }

    #[test]
    fn a_model_fits_another_resolution_only_at_its_aspect_ratio() {
        let half = fitted(camera(), (640, 360), "jackal").unwrap();
        assert_eq!((half.width, half.height, half.fx, half.fy, half.cx, half.cy), (640, 360, 320.0, 320.0, 320.0, 180.0));
        assert_eq!(fitted(camera(), (1280, 720), "jackal").unwrap(), camera());
        let e = fitted(camera(), (1224, 370), "jackal").unwrap_err();
        assert!(e.contains("1224x370") && e.contains("1280x720") && e.contains("[robot.jackal.camera]"), "{e}");
    }
}
