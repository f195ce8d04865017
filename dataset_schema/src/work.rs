//! The work protocol between the orchestrator and the model workers: a work item (one
//! labelled frame to edit) and its result (the frame's people and pairs). ros1msg-encoded
//! like the dataset, with the schemas below, so one codec serves both ends.

use crate::patch::PatchRect;
use crate::{Ros1Reader, Ros1Writer, SchemaError, SchemaResult, Waypoint, WAYPOINTS};

pub const WORK_ITEM_SCHEMA_NAME: &str = "salsa_msgs/WorkItem";
pub const WORK_RESULT_SCHEMA_NAME: &str = "salsa_msgs/WorkResult";

pub const WORK_ITEM_SCHEMA: &str = "\
# One frame for a worker to detect, filter and edit (see dataset_schema/SPEC.md, \"Work protocol\").
string item_id                    # stable: <bag>/<frame index>
string bag
uint32 frame_index
int64 stamp_ns
uint64 dataset_seed
salsa_msgs/Waypoint[8] waypoints  # robot frame at stamp_ns, m and rad
salsa_msgs/CameraModel camera
string image_format               # as the source bag says (jpeg)
uint8[] image                     # the camera bytes, untouched
string options_json               # worker options (relevance thresholds), JSON object
float32[] obstacles_x             # the frame's kept LiDAR points (as /salsa/obstacles), base_link at stamp_ns, m
float32[] obstacles_y
================================================================================
MSG: salsa_msgs/Waypoint
float64 x
float64 y
float64 yaw
================================================================================
MSG: salsa_msgs/CameraModel
uint32 width
uint32 height
float64 fx
float64 fy
float64 cx
float64 cy
float64[3] mount_xyz              # camera body in base_link, m
float64[3] mount_rpy              # rad
float64 base_height_m             # base_link above the ground plane
";

pub const WORK_RESULT_SCHEMA: &str = "\
# What a worker made of one work item.
uint8 STATUS_PAIRS=0              # pairs made (some may have been dropped)
uint8 STATUS_NO_PEOPLE=1
uint8 STATUS_NO_RELEVANT_PEOPLE=2
uint8 STATUS_ERROR=3              # the item could not be processed: see reason
string item_id
string worker_id
uint8 status
string reason
string people_json                # every detection with its relevance decision, JSON list
string backends_json              # detector, segmenter, editor: name, version, weights hash
string timings_json               # seconds per stage
salsa_msgs/Pair[] pairs           # verified and dropped pairs (see verified, drop_reason)
================================================================================
MSG: salsa_msgs/Pair
string pair_id
string variant
string kind                       # object, appearance, contrast
string category                   # object category, empty otherwise
string[] attributes               # what changed (appearance)
string contrast                   # low, original, high; empty otherwise
float64[] boxes                   # 4 per edited person: x0 y0 x1 y1, pixels
float64[] path_distance           # m, per edited person
float64 saliency_person
float64 saliency_edited
string prompt_id
string prompt_version
uint64 seed
float64 psnr_outside_mask         # dB, 100 when identical
float64 seam                      # gradient along the edit's border over its surroundings'; 0: no edit
bool verified
string drop_reason
uint32 patch_x                    # the patch: the rectangle of the frame holding every
uint32 patch_y                    # pixel the edit changed (SPEC.md, \"Pairs\")
uint32 patch_width
uint32 patch_height
uint8[] patch_png                 # the edited pixels of the patch, lossless; empty when dropped
uint8[] mask_png                  # edit mask over the patch, 255 inside; empty when dropped
";

#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub mount_xyz: [f64; 3],
    pub mount_rpy: [f64; 3],
    pub base_height_m: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct WorkItem {
    pub item_id: String,
    pub bag: String,
    pub frame_index: u32,
    pub stamp_ns: i64,
    pub dataset_seed: u64,
    pub waypoints: [Waypoint; WAYPOINTS],
    pub camera: CameraModel,
    pub image_format: String,
    pub image: Vec<u8>,
    pub options_json: String,
    /// The frame's kept LiDAR points, as `/salsa/obstacles` stores them (empty: no scan).
    pub obstacles_x: Vec<f32>,
    pub obstacles_y: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Pair {
    pub pair_id: String,
    pub variant: String,
    pub kind: String,
    pub category: String,
    pub attributes: Vec<String>,
    pub contrast: String,
    pub boxes: Vec<f64>,
    pub path_distance: Vec<f64>,
    pub saliency_person: f64,
    pub saliency_edited: f64,
    pub prompt_id: String,
    pub prompt_version: String,
    pub seed: u64,
    pub psnr_outside_mask: f64,
    /// The gradient energy along the edit mask's boundary over the image's own around it.
    pub seam: f64,
    pub verified: bool,
    pub drop_reason: String,
    pub patch: PatchRect,
    pub patch_png: Vec<u8>,
    pub mask_png: Vec<u8>,
}

pub const STATUS_PAIRS: u8 = 0;
pub const STATUS_NO_PEOPLE: u8 = 1;
pub const STATUS_NO_RELEVANT_PEOPLE: u8 = 2;
pub const STATUS_ERROR: u8 = 3;

#[derive(Debug, Clone, PartialEq, Default)]
pub struct WorkResult {
    pub item_id: String,
    pub worker_id: String,
    pub status: u8,
    pub reason: String,
    pub people_json: String,
    pub backends_json: String,
    pub timings_json: String,
    pub pairs: Vec<Pair>,
}

fn u64_write(w: &mut Ros1Writer, v: u64) {
    w.buf.extend_from_slice(&v.to_le_bytes());
}

fn u64_read(r: &mut Ros1Reader, field: &'static str) -> SchemaResult<u64> {
    Ok(r.i64(field)? as u64)
}

fn f64s_write(w: &mut Ros1Writer, v: &[f64]) {
    w.u32(v.len() as u32);
    for x in v {
        w.f64(*x);
    }
}

fn f64s_read(r: &mut Ros1Reader, field: &'static str) -> SchemaResult<Vec<f64>> {
    let n = r.array_len(field, 8)?;
    (0..n).map(|_| r.f64(field)).collect()
}

impl WorkItem {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Ros1Writer::with_capacity(self.image.len() + 512);
        w.string(&self.item_id);
        w.string(&self.bag);
        w.u32(self.frame_index);
        w.i64(self.stamp_ns);
        u64_write(&mut w, self.dataset_seed);
        for p in &self.waypoints {
            w.f64(p.x);
            w.f64(p.y);
            w.f64(p.yaw);
        }
        let c = &self.camera;
        w.u32(c.width);
        w.u32(c.height);
        for v in [c.fx, c.fy, c.cx, c.cy] {
            w.f64(v);
        }
        for v in c.mount_xyz.iter().chain(&c.mount_rpy) {
            w.f64(*v);
        }
        w.f64(c.base_height_m);
        w.string(&self.image_format);
        w.bytes(&self.image);
        w.string(&self.options_json);
        w.f32_array(&self.obstacles_x);
        w.f32_array(&self.obstacles_y);
        w.into_inner()
    }

    pub fn decode(data: &[u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, WORK_ITEM_SCHEMA_NAME);
        let item_id = r.string("item_id")?.to_owned();
        let bag = r.string("bag")?.to_owned();
        let frame_index = r.u32("frame_index")?;
        let stamp_ns = r.i64("stamp_ns")?;
        let dataset_seed = u64_read(&mut r, "dataset_seed")?;
        let mut waypoints = [Waypoint::default(); WAYPOINTS];
        for p in waypoints.iter_mut() {
            *p = Waypoint::new(r.f64("waypoints.x")?, r.f64("waypoints.y")?, r.f64("waypoints.yaw")?);
        }
        let width = r.u32("camera.width")?;
        let height = r.u32("camera.height")?;
        let fx = r.f64("camera.fx")?;
        let fy = r.f64("camera.fy")?;
        let cx = r.f64("camera.cx")?;
        let cy = r.f64("camera.cy")?;
        let mut mount_xyz = [0.0; 3];
        for v in mount_xyz.iter_mut() {
            *v = r.f64("camera.mount_xyz")?;
        }
        let mut mount_rpy = [0.0; 3];
        for v in mount_rpy.iter_mut() {
            *v = r.f64("camera.mount_rpy")?;
        }
        let base_height_m = r.f64("camera.base_height_m")?;
        let image_format = r.string("image_format")?.to_owned();
        let image = r.bytes("image")?.to_vec();
        let options_json = r.string("options_json")?.to_owned();
        let obstacles_x = r.f32_array("obstacles_x")?;
        let obstacles_y = r.f32_array("obstacles_y")?;
        if obstacles_x.len() != obstacles_y.len() {
            return Err(crate::SchemaError::BadLength {
                context: WORK_ITEM_SCHEMA_NAME,
                field: "obstacles_y",
                expected: obstacles_x.len(),
                found: obstacles_y.len(),
            });
        }
        r.finish()?;
        Ok(Self {
            item_id,
            bag,
            frame_index,
            stamp_ns,
            dataset_seed,
            waypoints,
            camera: CameraModel { width, height, fx, fy, cx, cy, mount_xyz, mount_rpy, base_height_m },
            image_format,
            image,
            options_json,
            obstacles_x,
            obstacles_y,
        })
    }
}

impl Pair {
    fn encode(&self, w: &mut Ros1Writer) {
        w.string(&self.pair_id);
        w.string(&self.variant);
        w.string(&self.kind);
        w.string(&self.category);
        w.u32(self.attributes.len() as u32);
        for a in &self.attributes {
            w.string(a);
        }
        w.string(&self.contrast);
        f64s_write(w, &self.boxes);
        f64s_write(w, &self.path_distance);
        w.f64(self.saliency_person);
        w.f64(self.saliency_edited);
        w.string(&self.prompt_id);
        w.string(&self.prompt_version);
        u64_write(w, self.seed);
        w.f64(self.psnr_outside_mask);
        w.f64(self.seam);
        w.u8(self.verified as u8);
        w.string(&self.drop_reason);
        for v in [self.patch.x, self.patch.y, self.patch.width, self.patch.height] {
            w.u32(v);
        }
        w.bytes(&self.patch_png);
        w.bytes(&self.mask_png);
    }

    fn decode(r: &mut Ros1Reader) -> SchemaResult<Self> {
        let pair_id = r.string("pairs.pair_id")?.to_owned();
        let variant = r.string("pairs.variant")?.to_owned();
        let kind = r.string("pairs.kind")?.to_owned();
        let category = r.string("pairs.category")?.to_owned();
        let n = r.array_len("pairs.attributes", 4)?;
        let attributes = (0..n).map(|_| r.string("pairs.attributes").map(str::to_owned)).collect::<SchemaResult<_>>()?;
        let contrast = r.string("pairs.contrast")?.to_owned();
        let boxes = f64s_read(r, "pairs.boxes")?;
        if boxes.len() % 4 != 0 {
            return Err(SchemaError::BadLength { context: WORK_RESULT_SCHEMA_NAME, field: "pairs.boxes", expected: 4, found: boxes.len() });
        }
        let path_distance = f64s_read(r, "pairs.path_distance")?;
        Ok(Self {
            pair_id,
            variant,
            kind,
            category,
            attributes,
            contrast,
            boxes,
            path_distance,
            saliency_person: r.f64("pairs.saliency_person")?,
            saliency_edited: r.f64("pairs.saliency_edited")?,
            prompt_id: r.string("pairs.prompt_id")?.to_owned(),
            prompt_version: r.string("pairs.prompt_version")?.to_owned(),
            seed: u64_read(r, "pairs.seed")?,
            psnr_outside_mask: r.f64("pairs.psnr_outside_mask")?,
            seam: r.f64("pairs.seam")?,
            verified: r.u8("pairs.verified")? != 0,
            drop_reason: r.string("pairs.drop_reason")?.to_owned(),
            patch: PatchRect {
                x: r.u32("pairs.patch_x")?,
                y: r.u32("pairs.patch_y")?,
                width: r.u32("pairs.patch_width")?,
                height: r.u32("pairs.patch_height")?,
            },
            patch_png: r.bytes("pairs.patch_png")?.to_vec(),
            mask_png: r.bytes("pairs.mask_png")?.to_vec(),
        })
    }
}

impl WorkResult {
    pub fn encode(&self) -> Vec<u8> {
        let size: usize = self.pairs.iter().map(|p| p.patch_png.len() + p.mask_png.len() + 512).sum();
        let mut w = Ros1Writer::with_capacity(size + 1024);
        w.string(&self.item_id);
        w.string(&self.worker_id);
        w.u8(self.status);
        w.string(&self.reason);
        w.string(&self.people_json);
        w.string(&self.backends_json);
        w.string(&self.timings_json);
        w.u32(self.pairs.len() as u32);
        for p in &self.pairs {
            p.encode(&mut w);
        }
        w.into_inner()
    }

    pub fn decode(data: &[u8]) -> SchemaResult<Self> {
        let mut r = Ros1Reader::new(data, WORK_RESULT_SCHEMA_NAME);
        let item_id = r.string("item_id")?.to_owned();
        let worker_id = r.string("worker_id")?.to_owned();
        let status = r.u8("status")?;
        if status > STATUS_ERROR {
            return Err(SchemaError::BadValue { context: WORK_RESULT_SCHEMA_NAME, field: "status", value: status.to_string(), expected: "0..3" });
        }
        let reason = r.string("reason")?.to_owned();
        let people_json = r.string("people_json")?.to_owned();
        let backends_json = r.string("backends_json")?.to_owned();
        let timings_json = r.string("timings_json")?.to_owned();
        let n = r.array_len("pairs", 100)?;
        let pairs = (0..n).map(|_| Pair::decode(&mut r)).collect::<SchemaResult<_>>()?;
        r.finish()?;
        Ok(Self { item_id, worker_id, status, reason, people_json, backends_json, timings_json, pairs })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item() -> WorkItem {
        WorkItem {
            item_id: "a.bag/3".into(),
            bag: "a.bag".into(),
            frame_index: 3,
            stamp_ns: 1_634_000_000_400_000_000,
            dataset_seed: u64::MAX - 5,
            waypoints: std::array::from_fn(|i| Waypoint::new(i as f64 * 0.4, 0.01, -0.2)),
            camera: CameraModel {
                width: 1280,
                height: 720,
                fx: 640.0,
                fy: 640.0,
                cx: 640.0,
                cy: 360.0,
                mount_xyz: [0.25, 0.0, 0.45],
                mount_rpy: [0.0, 0.1, 0.0],
                base_height_m: 0.0635,
            },
            image_format: "jpeg".into(),
            image: vec![0xff, 0xd8, 1, 2, 0xff, 0xd9],
            options_json: "{}".into(),
            obstacles_x: vec![1.5, -0.25],
            obstacles_y: vec![0.5, 3.0],
        }
    }

    #[test]
    fn work_item_round_trip() {
        let i = item();
        assert_eq!(WorkItem::decode(&i.encode()).unwrap(), i);
    }

    #[test]
    fn work_result_round_trip_and_truncation() {
        let r = WorkResult {
            item_id: "a.bag/3".into(),
            worker_id: "w1".into(),
            status: STATUS_PAIRS,
            reason: String::new(),
            people_json: "[]".into(),
            backends_json: "{}".into(),
            timings_json: "{}".into(),
            pairs: vec![Pair {
                pair_id: "p".into(),
                kind: "object".into(),
                boxes: vec![1.0, 2.0, 3.0, 4.0],
                path_distance: vec![0.5],
                attributes: vec!["pose".into()],
                verified: true,
                patch: PatchRect { x: 1, y: 2, width: 3, height: 4 },
                patch_png: vec![9; 10],
                seed: u64::MAX,
                ..Default::default()
            }],
        };
        let enc = r.encode();
        assert_eq!(WorkResult::decode(&enc).unwrap(), r);
        assert!(WorkResult::decode(&enc[..enc.len() - 1]).is_err());
        let mut bad = enc.clone();
        bad.push(0);
        assert!(WorkResult::decode(&bad).is_err());
    }
}
