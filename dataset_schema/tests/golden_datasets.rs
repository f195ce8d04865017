//! The golden datasets (`tests/fixtures/datasets/<format>/`): records as salsa binaries of
//! released formats wrote them, and `expected.json`, the same records as the `mcap` package's
//! stock ros1 decoder reads them with the files' own schemas. This reader must agree with it.

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use dataset_schema::pairs::FramePeople;
use dataset_schema::Dataset;
use serde_json::{json, Value};

fn golden(format: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/datasets").join(format)
}

/// The stock decoder's records of one file, by topic, in file order.
fn expected(format: &str, file: &str, topic: &str) -> Vec<Value> {
    let text = std::fs::read_to_string(golden(format).join("expected.json")).unwrap();
    let all: Value = serde_json::from_str(&text).unwrap();
    all[file].as_array().unwrap().iter().filter(|m| m["topic"] == topic).map(|m| m["value"].clone()).collect()
}

/// A JSON number as f64, null (the decoder's NaN) as NaN.
fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Equal, both unknown, or one JSON parse apart (serde_json's float parsing may miss the
/// nearest double by an ulp).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs()) || (a.is_nan() && b.is_nan())
}

#[test]
fn released_datasets_read_as_the_stock_decoder_reads_them() {
    for format in ["2.1", "3.0"] {
        let ds = Dataset::open(&golden(format)).unwrap();
        assert_eq!(ds.build_metadata().map(|m| m["format_version"].as_str()), Some(format));
        // Pairs: every stored field, and the patch and mask bytes.
        let want = expected(format, "pairs.mcap", "/salsa/pairs");
        let patches = expected(format, "pairs.mcap", "/salsa/pairs/patch");
        let masks = expected(format, "pairs.mcap", "/salsa/pairs/mask");
        assert_eq!(ds.pairs().len(), 3, "{format}");
        for (((p, w), patch), mask) in ds.pairs().iter().zip(&want).zip(&patches).zip(&masks) {
            let r = &p.record;
            let q = &r.pair;
            assert_eq!(
                json!([q.pair_id, r.bag, r.frame_index, r.stamp_ns, q.variant, q.kind, q.category, q.attributes, r.worker_id, r.backends_json]),
                json!([
                    w["pair_id"],
                    w["bag"],
                    w["frame_index"],
                    w["stamp_ns"],
                    w["variant"],
                    w["kind"],
                    w["category"],
                    w["attributes"],
                    w["worker_id"],
                    w["backends_json"]
                ]),
                "{format}"
            );
            let boxes: Vec<f64> = q.boxes.iter().flatten().copied().collect();
            assert_eq!(
                json!([boxes, q.path_distance, q.seed, q.verified, [q.patch.x, q.patch.y, q.patch.width, q.patch.height]]),
                json!([w["boxes"], w["path_distance"], w["seed"], w["verified"], [w["patch_x"], w["patch_y"], w["patch_width"], w["patch_height"]]])
            );
            for (name, value) in [
                ("saliency_person", q.saliency_person),
                ("saliency_edited", q.saliency_edited),
                ("psnr_outside_mask", q.psnr_outside_mask),
                ("seam", q.seam),
                ("real_fill_share", q.real_fill_share),
                ("off_surface_share", q.off_surface_share),
                ("cloned_share", q.cloned_share),
            ] {
                // A field the format did not have reads as unknown.
                assert!(same(value, num(&w[name])), "{format} {name}: {value} against {}", w[name]);
            }
            let (patch_png, mask_png) = ds.pair_images(p).unwrap();
            assert_eq!(
                (crc32fast::hash(patch_png), crc32fast::hash(mask_png)),
                (patch["data"]["crc32"].as_u64().unwrap() as u32, mask["data"]["crc32"].as_u64().unwrap() as u32)
            );
        }
        // The frame, and its people in the layout of its format.
        let frame = &expected(format, "frames.mcap", "/salsa/frames")[0];
        let f = ds.frames().next().unwrap();
        assert_eq!(
            json!([f.record.bag, f.record.index, f.record.stamp_ns, f.record.oracle_index, f.record.clearance, f.record.weight]),
            json!([frame["bag"], frame["index"], frame["stamp_ns"], frame["oracle_index"], frame["clearance"], frame["weight"]])
        );
        let people = ds.people(f).unwrap().unwrap();
        let stored = &expected(format, "pairs.mcap", "/salsa/people")[0];
        check_people(format, &people, stored);
    }
}

/// The people salsa reads are those the file stores: typed messages (3.0) or JSON text (2.x).
fn check_people(format: &str, people: &FramePeople, stored: &Value) {
    let stored_people: Vec<Value> = match stored.get("people_json") {
        Some(text) => serde_json::from_str(text.as_str().unwrap()).unwrap(),
        None => stored["people"].as_array().unwrap().clone(),
    };
    assert_eq!(people.people.len(), stored_people.len(), "{format}");
    for (p, s) in people.people.iter().zip(&stored_people) {
        let stored_box: Vec<f64> = s["box"].as_array().unwrap().iter().map(num).collect();
        assert_eq!((p.r#box.to_vec(), p.relevant), (stored_box, s["relevant"].as_bool().unwrap()), "{format}");
        assert!(same(p.score, num(&s["score"])), "{format}");
    }
    assert_eq!(
        (people.bag.as_str(), people.frame_index, people.pairs_verified),
        (stored["bag"].as_str().unwrap(), 1, stored["pairs_verified"].as_u64().unwrap() as u32)
    );
}

#[test]
fn a_released_build_and_the_next_store_the_same_people_and_pairs() {
    // The 2.1 and 3.0 golden datasets are builds of one bag with one configuration and the
    // same models, by the binaries of those formats: their people and pairs are the same
    // records (their ids differ: an id hashes the workers' code).
    let (old_ds, new_ds) = (Dataset::open(&golden("2.1")).unwrap(), Dataset::open(&golden("3.0")).unwrap());
    for (a, b) in old_ds.pairs().iter().zip(new_ds.pairs()) {
        let (mut a, b) = (a.record.pair.clone(), &b.record.pair);
        assert!(a.off_surface_share.is_nan() && !b.off_surface_share.is_nan());
        (a.pair_id, a.off_surface_share, a.cloned_share) = (b.pair_id.clone(), b.off_surface_share, b.cloned_share);
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }
    let people = |ds: &Dataset| {
        let f = ds.frames().next().unwrap();
        ds.people(f).unwrap().unwrap()
    };
    let (old, new) = (people(&old_ds), people(&new_ds));
    assert!(!new.people.is_empty());
    assert_eq!(old.people.len(), new.people.len());
    for (a, b) in old.people.iter().zip(&new.people) {
        assert_eq!(
            (a.r#box, a.relevant, &a.reason, &a.ground, &a.judged, &a.objects.len()),
            (b.r#box, b.relevant, &b.reason, &b.ground, &b.judged, &b.objects.len())
        );
    }
    let variants = |f: &FramePeople| f.dropped.iter().map(|d| (d.variant.clone(), d.reason.clone())).collect::<Vec<_>>();
    assert_eq!(variants(&old), variants(&new));
}
