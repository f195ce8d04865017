//! The work protocol between the orchestrator and the model workers: a work item (one
//! labelled frame to edit) and its result (the frame's people and pairs). ros1msg-encoded
//! like the dataset, with the schemas below, so one codec serves both ends.

use crate::record::{Invariants, Ros1Field};
use crate::{Ros1Reader, Ros1Writer, SchemaError, SchemaResult};
use serde::Serialize;

pub const WORK_ITEM_SCHEMA_NAME: &str = <WorkItem as crate::record::Message>::NAME;
pub const WORK_RESULT_SCHEMA_NAME: &str = <WorkResult as crate::record::Message>::NAME;

pub const STATUS_PAIRS: u8 = 0;
pub const STATUS_NO_PEOPLE: u8 = 1;
pub const STATUS_NO_RELEVANT_PEOPLE: u8 = 2;
pub const STATUS_ERROR: u8 = 3;

/// Frames to verified pairs: how a frame's result counts, in the build's counts (`salsa.build`
/// key `counts`, per bag) and in the report alike, so that the two cannot disagree.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Funnel {
    pub frames: u64,
    pub frames_with_people: u64,
    pub relevant_frames: u64,
    /// Frames whose worker failed (STATUS_ERROR or an unknown status).
    pub failed_frames: u64,
    pub pairs_generated: u64,
    pub pairs_verified: u64,
}

impl Funnel {
    /// One frame's result: its status and its pairs, generated and verified. `frames` is the
    /// caller's to count, since it also counts frames that have no result yet.
    pub fn add_result(&mut self, status: u8, pairs_generated: u64, pairs_verified: u64) {
        match status {
            STATUS_PAIRS => {
                self.frames_with_people += 1;
                self.relevant_frames += 1;
            }
            STATUS_NO_RELEVANT_PEOPLE => self.frames_with_people += 1,
            STATUS_NO_PEOPLE => {}
            _ => self.failed_frames += 1,
        }
        self.pairs_generated += pairs_generated;
        self.pairs_verified += pairs_verified;
    }

    pub fn add(&mut self, other: &Funnel) {
        self.frames += other.frames;
        self.frames_with_people += other.frames_with_people;
        self.relevant_frames += other.relevant_frames;
        self.failed_frames += other.failed_frames;
        self.pairs_generated += other.pairs_generated;
        self.pairs_verified += other.pairs_verified;
    }
}

/// The work protocol's records, declared once (`record.rs`): `work_records!(m)` hands the
/// declaration to the macro `m`. This crate gives it to `ros1_records!` (the structs and
/// their encoding); the Python extension to its own (the dict conversion and the stubs).
#[macro_export]
macro_rules! work_records {
    ($callback:ident) => {
        $callback! {
            /// A camera's pinhole model and its mount on the robot.
            message CameraModel ("salsa_msgs/CameraModel", align 34) {
                width: u32,
                height: u32,
                fx: f64,
                fy: f64,
                cx: f64,
                cy: f64,
                /// camera body in base_link, m
                mount_xyz: [f64; 3],
                /// rad
                mount_rpy: [f64; 3],
                /// base_link above the ground plane
                base_height_m: f64,
                /// profile, config, camera_info or fitted (definitions.rs, INTRINSICS_SOURCES)
                intrinsics_source: String,
                /// profile, config or fitted (MOUNT_SOURCES)
                mount_source: String,
            }

            /// A camera frame of the same bag near a work item's, whose pixels can show what a
            /// person hides in the item's frame (SPEC.md, "Work protocol").
            message NearbyImage ("salsa_msgs/NearbyImage", align 34) {
                stamp_ns: i64,
                /// as the source bag says (jpeg)
                image_format: String,
                /// the camera bytes, untouched; empty: ask the orchestrator (salsa/J/nearby)
                image: Vec<u8>,
            }

            /// One frame for a worker to detect, filter and edit (see dataset_schema/SPEC.md, "Work protocol").
            message WorkItem ("salsa_msgs/WorkItem", align 34) {
                /// stable: <bag>/<frame index>
                item_id: String,
                bag: String,
                frame_index: u32,
                stamp_ns: i64,
                dataset_seed: u64,
                /// robot frame at stamp_ns, m and rad
                waypoints: [$crate::Waypoint; $crate::WAYPOINTS],
                camera: $crate::work::CameraModel,
                /// as the source bag says (jpeg)
                image_format: String,
                /// the camera bytes, untouched
                image: Vec<u8>,
                /// worker options (relevance thresholds, the build's identity), JSON object
                options_json: String,
                /// the frame's kept LiDAR points (as /salsa/obstacles), base_link at stamp_ns, m
                obstacles_x: Vec<f32>,
                obstacles_y: Vec<f32>,
                /// frames of the same bag within [build] nearby_seconds, in time order
                nearby: Vec<$crate::work::NearbyImage>,
            }

            /// One counterfactual pair a worker made, verified or dropped.
            message Pair ("salsa_msgs/Pair", align 34, visitable) {
                pair_id: String,
                variant: String,
                /// object, appearance, contrast
                kind: String,
                /// object category, empty otherwise
                category: String,
                /// what changed (appearance)
                attributes: Vec<String>,
                /// low, original, high; empty otherwise
                contrast: String,
                /// one [x0, y0, x1, y1] per edited person, pixels
                boxes: $crate::work::Boxes,
                /// m, per edited person
                path_distance: Vec<f64>,
                /// delta E of the person against its surroundings
                saliency_person: f64,
                /// the same of the edited region
                saliency_edited: f64,
                prompt_id: String,
                prompt_version: String,
                seed: u64,
                /// dB, 100 when identical
                psnr_outside_mask: f64,
                /// gradient along the edit's border over its surroundings'; 0: no edit
                seam: f64,
                /// share of the removal hole filled from nearby frames' pixels; 0: none, or no removal
                real_fill_share: f64,
                /// share of the removal's image fill unlike the surfaces beside the hole in its rows; 0: no image fill
                off_surface_share: f64,
                verified: bool,
                drop_reason: String,
                /// the rectangle of the frame holding every pixel the edit changed (SPEC.md, "Pairs")
                patch: $crate::patch::PatchRect,
                /// the edited pixels of the patch, lossless; empty when dropped
                patch_png: Vec<u8>,
                /// edit mask over the patch, 255 inside; empty when dropped
                mask_png: Vec<u8>,
                /// share of the removal's image fill that copies one place of the frame (its largest copied set of textured tiles, measures.py); 0: no image fill
                cloned_share: f64,
            }

            /// One judge's verdict on one person in the edited scene of one pair.
            #[derive(Serialize)]
            message Verdict ("salsa_msgs/Verdict", align 34) {
                /// the pair whose edited scene was judged
                variant: String,
                /// the judge's backend name
                judge: String,
                /// detector (the pipeline's own), judge (a model of another family) or remains (definitions.rs, JUDGE_ROLES)
                role: String,
                /// whether it still saw a person there
                person: bool,
                /// its score; for remains, the share of the hole that leftover person pixels make up
                score: f64,
            }

            /// What an object pair drew in a person's place.
            #[derive(Serialize)]
            message PlacedObject ("salsa_msgs/PlacedObject", align 34) {
                /// the object pair
                variant: String,
                category: String,
                /// m, the object's real height
                height_m: f64,
                /// its height in pixels at distance_m
                height_px: f64,
                /// m, from the camera to the contact along the optical axis
                distance_m: f64,
                /// renderer, exemplar:<file> or the generative model's name
                source: String,
            }

            /// One detection and what the relevance filter decided of it (SPEC.md, "People records"). An empty array is a value not known.
            #[derive(Serialize)]
            message Person ("salsa_msgs/Person", align 34) {
                /// x0, y0, x1, y1, pixels
                r#box: [f64; 4],
                /// the detector's score
                score: f64,
                /// whether the person matters to the robot's next moves
                relevant: bool,
                /// why not (definitions.rs, RELEVANCE_REASONS); none when relevant
                reason: Option<String>,
                /// ground contact in base_link at the frame's time, m
                ground: Option<[f64; 2]>,
                /// m from the recorded path
                path_distance: Option<f64>,
                /// what placed the ground contact (GROUND_SOURCES)
                ground_source: Option<String>,
                /// how sure the ground contact is (PLACEMENTS)
                placement: Option<String>,
                /// m, to the LiDAR-placed person
                lidar_distance: Option<f64>,
                /// m, to the back-projected contact pixel
                camera_distance: Option<f64>,
                /// m, the two placements' difference
                disagreement: Option<f64>,
                /// whether the feet are in view; none: not looked at
                feet_visible: Option<bool>,
                /// the contact pixel (u, v)
                contact_px: Option<[f64; 2]>,
                /// what found it (landmarks, mask, box)
                contact_source: Option<String>,
                /// per pair that edits this person, each judge's verdict
                judged: Vec<$crate::work::Verdict>,
                /// per object pair that replaces this person, what stood in their place
                objects: Vec<$crate::work::PlacedObject>,
            }

            /// What a worker made of one work item.
            message WorkResult ("salsa_msgs/WorkResult", align 34) {
                @const "uint8 STATUS_PAIRS=0" # "pairs made (some may have been dropped)";
                @const "uint8 STATUS_NO_PEOPLE=1";
                @const "uint8 STATUS_NO_RELEVANT_PEOPLE=2";
                @const "uint8 STATUS_ERROR=3" # "the item could not be processed: see reason";
                item_id: String,
                worker_id: String,
                status: u8,
                reason: String,
                /// every detection with its relevance decision, in detection order
                people: Vec<$crate::work::Person>,
                /// detector, segmenter, editor: name, version, weights hash
                backends_json: String,
                /// seconds per stage
                timings_json: String,
                /// verified and dropped pairs (see verified, drop_reason)
                pairs: Vec<$crate::work::Pair>,
            }
        }
    };
}

crate::work_records!(ros1_records);
use crate::ros1_records;

/// People's boxes, one `[x0, y0, x1, y1]` each in pixels; on the wire a `float64[]` of four
/// values a box.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Boxes(pub Vec<[f64; 4]>);

impl crate::record::Stored for Boxes {}

impl std::ops::Deref for Boxes {
    type Target = Vec<[f64; 4]>;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl Ros1Field for Boxes {
    fn ros_type() -> String {
        "float64[]".to_owned()
    }
    fn min_size() -> usize {
        4
    }
    fn write(&self, w: &mut Ros1Writer) {
        w.u32(4 * self.0.len() as u32);
        for b in &self.0 {
            for v in b {
                w.f64(*v);
            }
        }
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        let n = r.array_len(field, 8)?;
        if n % 4 != 0 {
            return Err(SchemaError::BadLength { context: r.context(), field, expected: 4 * n.div_ceil(4), found: n });
        }
        (0..n / 4).map(|_| Ok([r.f64(field)?, r.f64(field)?, r.f64(field)?, r.f64(field)?])).collect::<SchemaResult<_>>().map(Boxes)
    }
}

/// A sensor body -> base_link rotation from its roll, pitch and yaw (rad; ZYX: yaw, then pitch,
/// then roll), row-major. The one implementation: salsa's transforms, its calibration and the
/// workers' projection (`_codec.mount_rotation`) all use it.
pub fn mount_rotation([roll, pitch, yaw]: [f64; 3]) -> [[f64; 3]; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], [-sp, cp * sr, cp * cr]]
}

impl CameraModel {
    /// Camera body -> base_link.
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        mount_rotation(self.mount_rpy)
    }

    /// The same camera at another resolution (its images were resized).
    pub fn scaled(&self, width: u32, height: u32) -> CameraModel {
        let (sx, sy) = (f64::from(width) / f64::from(self.width), f64::from(height) / f64::from(self.height));
        CameraModel { width, height, fx: self.fx * sx, fy: self.fy * sy, cx: self.cx * sx, cy: self.cy * sy, ..self.clone() }
    }
}

impl Invariants for CameraModel {
    fn check(&self) -> SchemaResult<()> {
        use crate::definitions::{INTRINSICS_SOURCES, MOUNT_SOURCES};
        one_of("salsa_msgs/CameraModel", "intrinsics_source", &self.intrinsics_source, &INTRINSICS_SOURCES)?;
        one_of("salsa_msgs/CameraModel", "mount_source", &self.mount_source, &MOUNT_SOURCES)
    }
}

impl Invariants for Pair {
    fn check(&self) -> SchemaResult<()> {
        for (field, share) in [("real_fill_share", self.real_fill_share), ("off_surface_share", self.off_surface_share), ("cloned_share", self.cloned_share)] {
            if !(0.0..=1.0).contains(&share) {
                return Err(SchemaError::BadValue { context: "salsa_msgs/Pair", field, value: share.to_string(), expected: "a share, 0 to 1" });
            }
        }
        Ok(())
    }
}

/// `value` is one of `names`, or an error naming the field.
fn one_of(context: &'static str, field: &'static str, value: &str, names: &[&str]) -> SchemaResult<()> {
    if names.contains(&value) {
        Ok(())
    } else {
        Err(SchemaError::BadValue { context, field, value: value.to_owned(), expected: "a name of definitions.rs" })
    }
}

impl Invariants for Person {
    fn check(&self) -> SchemaResult<()> {
        use crate::definitions::{CONTACT_SOURCES, GROUND_SOURCES, PLACEMENTS, RELEVANCE_REASONS};
        let context = "salsa_msgs/Person";
        for (field, value, names) in [
            ("reason", &self.reason, &RELEVANCE_REASONS[..]),
            ("ground_source", &self.ground_source, &GROUND_SOURCES[..]),
            ("placement", &self.placement, &PLACEMENTS[..]),
            ("contact_source", &self.contact_source, &CONTACT_SOURCES[..]),
        ] {
            if let Some(v) = value {
                one_of(context, field, v, names)?;
            }
        }
        Ok(())
    }
}

impl Invariants for Verdict {
    fn check(&self) -> SchemaResult<()> {
        one_of("salsa_msgs/Verdict", "role", &self.role, &crate::definitions::JUDGE_ROLES)
    }
}

impl Invariants for PlacedObject {
    fn check(&self) -> SchemaResult<()> {
        one_of("salsa_msgs/PlacedObject", "category", &self.category, &crate::definitions::OBJECT_CATEGORIES)
    }
}

impl Invariants for NearbyImage {}

impl Invariants for WorkItem {
    fn check(&self) -> SchemaResult<()> {
        if self.obstacles_x.len() != self.obstacles_y.len() {
            return Err(SchemaError::BadLength {
                context: WORK_ITEM_SCHEMA_NAME,
                field: "obstacles_y",
                expected: self.obstacles_x.len(),
                found: self.obstacles_y.len(),
            });
        }
        Ok(())
    }
}

impl Invariants for WorkResult {
    fn check(&self) -> SchemaResult<()> {
        if self.status > STATUS_ERROR {
            return Err(SchemaError::BadValue { context: WORK_RESULT_SCHEMA_NAME, field: "status", value: self.status.to_string(), expected: "0..3" });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::patch::PatchRect;
    use crate::Waypoint;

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
                intrinsics_source: "camera_info".into(),
                mount_source: "profile".into(),
            },
            image_format: "jpeg".into(),
            image: vec![0xff, 0xd8, 1, 2, 0xff, 0xd9],
            options_json: "{}".into(),
            obstacles_x: vec![1.5, -0.25],
            obstacles_y: vec![0.5, 3.0],
            nearby: vec![NearbyImage { stamp_ns: 7, image_format: "jpeg".into(), image: vec![0xff, 0xd8, 3, 0xff, 0xd9] }],
        }
    }

    #[test]
    fn work_item_round_trip() {
        let i = item();
        assert_eq!(WorkItem::decode(&i.encode()).unwrap(), i);
    }

    #[test]
    fn a_pair_whose_share_is_not_a_share_is_refused() {
        for (pair, field) in [
            (Pair { real_fill_share: 1.5, ..Default::default() }, "real_fill_share"),
            (Pair { off_surface_share: 1.5, ..Default::default() }, "off_surface_share"),
            (Pair { cloned_share: 1.5, ..Default::default() }, "cloned_share"),
        ] {
            let r = WorkResult { pairs: vec![pair], ..Default::default() };
            let e = WorkResult::decode(&r.encode()).unwrap_err().to_string();
            assert!(e.contains(field) && e.contains("1.5"), "{e}");
        }
    }

    #[test]
    fn a_camera_source_that_is_not_declared_is_refused() {
        let mut i = item();
        i.camera.mount_source = "guessed".into();
        let e = WorkItem::decode(&i.encode()).unwrap_err().to_string();
        assert!(e.contains("mount_source") && e.contains("guessed"), "{e}");
    }

    #[test]
    fn a_person_s_undeclared_name_is_refused_naming_the_field() {
        let person = |p: Person| WorkResult { people: vec![p], ..Default::default() };
        for (p, field) in [
            (Person { placement: Some("guessed".into()), ..Default::default() }, "placement"),
            (Person { reason: Some("too_small".into()), ..Default::default() }, "reason"),
            (Person { judged: vec![Verdict { role: "oracle".into(), ..Default::default() }], ..Default::default() }, "role"),
            (Person { objects: vec![PlacedObject { category: "bench".into(), ..Default::default() }], ..Default::default() }, "category"),
        ] {
            let e = WorkResult::decode(&person(p).encode()).unwrap_err().to_string();
            assert!(e.contains(&format!("`{field}`")), "{e}");
        }
        assert!(WorkResult::decode(&person(Person { reason: Some("area_small".into()), ..Default::default() }).encode()).is_ok());
    }

    #[test]
    fn work_result_round_trip_and_truncation() {
        let r = WorkResult {
            item_id: "a.bag/3".into(),
            worker_id: "w1".into(),
            status: STATUS_PAIRS,
            reason: String::new(),
            people: vec![Person {
                r#box: [1.0, 2.0, 3.0, 4.0],
                score: 0.9,
                relevant: true,
                ground: Some([4.0, -0.5]),
                feet_visible: Some(true),
                contact_source: Some("landmarks".into()),
                judged: vec![Verdict { variant: "p".into(), judge: "hog".into(), role: "judge".into(), person: false, score: 0.0 }],
                objects: vec![PlacedObject {
                    variant: "p".into(),
                    category: "traffic_cone".into(),
                    height_m: 0.7,
                    height_px: 50.0,
                    distance_m: 6.0,
                    source: "renderer".into(),
                }],
                ..Default::default()
            }],
            backends_json: "{}".into(),
            timings_json: "{}".into(),
            pairs: vec![Pair {
                pair_id: "p".into(),
                kind: "object".into(),
                boxes: Boxes(vec![[1.0, 2.0, 3.0, 4.0]]),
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

    #[test]
    fn a_frames_result_counts_once_by_its_status() {
        let mut f = Funnel::default();
        for (status, made, verified) in [(STATUS_PAIRS, 14, 11), (STATUS_NO_RELEVANT_PEOPLE, 0, 0), (STATUS_NO_PEOPLE, 0, 0), (STATUS_ERROR, 0, 0), (9, 0, 0)] {
            f.frames += 1;
            f.add_result(status, made, verified);
        }
        let expected = Funnel { frames: 5, frames_with_people: 2, relevant_frames: 1, failed_frames: 2, pairs_generated: 14, pairs_verified: 11 };
        assert_eq!(f, expected);
        let mut total = Funnel::default();
        total.add(&f);
        total.add(&f);
        assert_eq!((total.frames, total.failed_frames, total.pairs_verified), (10, 4, 22));
        // The build's counts keep their JSON shape: the funnel's fields at the top level.
        let json = serde_json::to_value(f).unwrap();
        assert_eq!(json["frames_with_people"], 2);
    }
}
