//! The names and thresholds the orchestrator and the workers share (SPEC.md, "Pairs" and
//! "Work protocol"): defined here once, used by the Rust side directly and by the Python
//! workers through `salsa_workers._codec`.

/// The static objects a person is replaced with, in this order (prompts/objects.toml holds
/// one entry for each).
pub const OBJECT_CATEGORIES: [&str; 7] =
    ["trash_can", "traffic_cone", "fire_hydrant", "potted_plant", "stone_bollard", "yellow_parking_bollard", "recycling_bin"];

/// A pair's `kind`.
pub const PAIR_KINDS: [&str; 3] = ["object", "appearance", "contrast"];

/// A contrast variant's `contrast`.
pub const CONTRASTS: [&str; 3] = ["low", "original", "high"];

/// A work result's `status` codes (`WorkResult.status`, `FramePeople.status`), by name; the
/// code is the position. `reason` carries the name for statuses 1 and 2.
pub const STATUS_NAMES: [&str; 4] = ["pairs", "no_people", "no_relevant_people", "error"];

/// Verification: the pixels outside an edit mask dilated by `VERIFY_DILATE_PX` must be
/// unchanged to at least this PSNR (dB)...
pub const MIN_PSNR_OUTSIDE_DB: f64 = 60.0;
/// ...which is reported as this when they are identical.
pub const PSNR_IDENTICAL_DB: f64 = 100.0;
pub const VERIFY_DILATE_PX: u32 = 3;
/// "The detector fires at a person's place": a person detection of at least this score
/// whose box has at least this IoU with the replaced person's box.
pub const VERIFY_SCORE: f64 = 0.15;
pub const VERIFY_IOU: f64 = 0.3;
/// Edits of a person's own pixels (clothing, contrast, a generative redraw) change nothing
/// outside the person's mask grown by this many pixels.
pub const PERSON_EDGE_PX: u32 = 4;
/// Removal keeps off every other person's mask grown by this many pixels.
pub const BYSTANDER_MARGIN_PX: u32 = 4;
/// A person the edit did not mean to touch is kept when the detector still finds them in the
/// edited scene at the place it found them in the original, with at least this IoU.
pub const BYSTANDER_IOU: f64 = 0.7;

/// Every reason a generated pair is dropped (`drop_reason`, `dropped_json`; SPEC.md, "Pairs").
pub const DROP_REASONS: [&str; 14] = [
    // Pixels outside the edit mask changed.
    "outside_mask_changed",
    // A person-only edit changed pixels outside the person's mask grown by PERSON_EDGE_PX.
    "outside_person_changed",
    // A person-only edit of a person whose segmenter gave only their box (a rectangle).
    "no_person_mask",
    // Object pairs: the detector, or the judge, still finds the replaced person...
    "person_still_detected",
    "person_found_by_judge",
    // ...or a second segmenter finds person pixels touching the hole (a leftover limb).
    "person_remains",
    // Appearance variants: the detector, or the judge, no longer finds the person.
    "person_not_detected",
    "person_not_found_by_judge",
    // A removal's image fill copies a piece of the frame's own structure (text, a logo,
    // windows, a post) far more than the frame repeats itself by chance.
    "cloned_structure",
    // An object pair's image fill is unlike the surfaces beside the hole in the same rows over
    // much of it (a facade over a windscreen, paving in the sky).
    "fill_off_surface",
    // Another person in the scene is no longer found where they were.
    "bystander_changed",
    // Identity variants: no bank, none at the person's scale, or only people like them.
    "no_bank_person",
    "no_bank_person_at_scale",
    "no_other_bank_person",
];

/// Every reason a detection is not relevant (a person record's `reason`; SPEC.md, "Relevance
/// and ground contact"), in the order the filter tries them.
pub const RELEVANCE_REASONS: [&str; 9] = [
    "area_small",
    "area_large",
    "cut_off",
    "cut_off_side",
    "feet_not_visible",
    "above_horizon",
    // Placed only by a guess: see PLACEMENTS.
    "unplaced",
    "out_of_range",
    "off_path",
];

/// How a person's ground contact was placed (a person record's `placement`; SPEC.md,
/// "Relevance and ground contact"). The last two leave the person `unplaced`.
pub const PLACEMENTS: [&str; 5] = [
    // The LiDAR, and the calibrated camera model agrees within the bound.
    "lidar_confirmed",
    // The LiDAR; the camera model is not calibrated (or its ray misses the ground), so
    // nothing confirms it.
    "lidar",
    // The calibrated camera model only: the LiDAR does not see the person.
    "camera",
    // The LiDAR and the calibrated camera model disagree beyond the bound (one is wrong),
    // or the LiDAR sees through the place the camera gives.
    "disagreement",
    // Only a camera model that is not calibrated: a guess.
    "assumed_camera",
];

/// What placed a person's ground contact (a person record's `ground_source`).
pub const GROUND_SOURCES: [&str; 2] = ["lidar", "camera"];
/// What found a person's contact pixel (`contact_source`): the pose model's foot landmarks,
/// the mask's lowest pixels, or the box's bottom edge.
pub const CONTACT_SOURCES: [&str; 3] = ["landmarks", "mask", "box"];
/// A verdict's `role`: the pipeline's own detector, a judge of another model family, or the
/// second segmenter looking for leftover person pixels at an object pair's hole.
pub const JUDGE_ROLES: [&str; 3] = ["detector", "judge", "remains"];

/// Where a work item's camera intrinsics came from (`CameraModel.intrinsics_source`): the
/// robot profile's assumption, the user's config, the bag's CameraInfo, or the build's
/// calibration pass.
pub const INTRINSICS_SOURCES: [&str; 4] = ["profile", "config", "camera_info", "fitted"];
/// Where its mount came from (`CameraModel.mount_source`). A model is calibrated when neither
/// is `profile`.
pub const MOUNT_SOURCES: [&str; 3] = ["profile", "config", "fitted"];

/// The drop reasons that say an object pair's replaced person is still found (by the
/// detector, or by the judge): the report's "object pairs where the person is still found".
pub const PERSON_STILL_FOUND: [&str; 2] = ["person_still_detected", "person_found_by_judge"];

/// A worker says it is alive (and which item it works on) this often, in seconds, on
/// `salsa/J/progress/W` ("Work protocol"); an orchestrator takes an item back only after
/// several beats are missed (`[build] heartbeat_timeout_secs`, at least 4 beats).
pub const HEARTBEAT_SECS: f64 = 2.0;

/// How an error reply begins when the worker refuses an item because its identity is not
/// the one the build expects (the item's `identity` option): the worker's fault, not the
/// frame's.
pub const IDENTITY_MISMATCH: &str = "identity mismatch";

/// Settings every zenoh session of salsa gets on top of its mode and endpoints: no
/// multicast or gossip scouting, so a session reaches exactly the endpoints it is given.
pub const ZENOH_SESSION_SETTINGS: [(&str, &str); 2] = [("scouting/multicast/enabled", "false"), ("scouting/gossip/enabled", "false")];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_names_match_the_work_result_schema_constants() {
        for (code, name) in STATUS_NAMES.iter().enumerate() {
            let line = format!("uint8 STATUS_{}={code}", name.to_uppercase());
            use crate::record::Message;
            assert!(crate::work::WorkResult::schema().contains(&line), "{line}");
            assert!(crate::pairs::FramePeople::schema().contains(&line), "{line}");
        }
        assert_eq!(crate::work::STATUS_ERROR as usize, STATUS_NAMES.iter().position(|n| *n == "error").unwrap());
    }

    #[test]
    fn the_named_subsets_of_drop_reasons_are_drop_reasons() {
        assert!(PERSON_STILL_FOUND.iter().all(|r| DROP_REASONS.contains(r)));
        let mut all = DROP_REASONS.to_vec();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), DROP_REASONS.len());
    }

    #[test]
    fn every_category_has_its_prompt_and_nothing_else_does() {
        let text = include_str!("../../prompts/objects.toml");
        let headers: Vec<&str> = text.lines().filter_map(|l| l.trim().strip_prefix("[objects.")?.strip_suffix(']')).collect();
        let mut got: Vec<&str> = headers.iter().map(|h| h.split('.').next().unwrap_or(h)).collect();
        got.dedup();
        let mut want = OBJECT_CATEGORIES.to_vec();
        want.sort();
        got.sort();
        got.dedup();
        assert_eq!(got, want);
    }
}
