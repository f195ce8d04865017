//! The golden bags of `tests/fixtures/bags/`, written by Python `rosbags` in the three chunk
//! compressions: salsa's reader and decoders must produce what `rosbags` decoded
//! (`expected.json`, made by `tests/fixtures/make_fixtures.py`).

// Helpers of a test crate unwrap like its tests (clippy.toml allows it in #[test] only).
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use salsa::bag::Bag;
use salsa::msgs;
use serde_json::{json, Value};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/bags")
}

fn decode_all(bag: &Bag) -> Vec<Value> {
    let mut out = Vec::new();
    let mut entries = bag.index.clone();
    entries.sort_by_key(|e| (e.time_ns, e.conn));
    bag.read_messages(&entries, |conn, e, data| {
        let mut rec = json!({"topic": conn.topic, "time_ns": e.time_ns});
        let m = rec.as_object_mut().unwrap();
        match conn.msg_type.as_str() {
            msgs::ODOMETRY => {
                let o = msgs::decode_odometry(data).unwrap();
                m.insert("header_ns".into(), json!(o.header_stamp_ns));
                m.insert("x".into(), json!(o.x));
                m.insert("y".into(), json!(o.y));
                m.insert("yaw".into(), json!(o.yaw));
            }
            msgs::TF_MESSAGE => {
                let t: Vec<Value> = msgs::decode_tf(data)
                    .unwrap()
                    .into_iter()
                    .map(|t| {
                        let q = t.transform.rotation;
                        json!({"parent": t.parent, "child": t.child, "translation": t.transform.translation, "rotation": [q.x, q.y, q.z, q.w]})
                    })
                    .collect();
                m.insert("transforms".into(), json!(t));
            }
            msgs::COMPRESSED_IMAGE => {
                let i = msgs::decode_compressed_image(data).unwrap();
                let hex: String = i.data.iter().map(|b| format!("{b:02x}")).collect();
                m.insert("format".into(), json!(i.format));
                m.insert("data_hex".into(), json!(hex));
            }
            msgs::POINT_CLOUD2 | msgs::VELODYNE_SCAN => {
                let c = if conn.msg_type == msgs::POINT_CLOUD2 { msgs::decode_pointcloud2(data).unwrap() } else { msgs::decode_velodyne_scan(data).unwrap() };
                let pts: Vec<Value> = c.points.iter().map(|p| p.iter().map(|v| if v.is_nan() { Value::Null } else { json!(*v as f64) }).collect()).collect();
                m.insert("points".into(), json!(pts));
            }
            other => panic!("unexpected type {other}"),
        }
        out.push(rec);
        Ok(())
    })
    .unwrap();
    out
}

/// Equal, with numbers within `tol` relative (points are f32 here, f64 in rosbags).
fn assert_close(a: &Value, b: &Value, tol: f64, path: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{path}: {x} vs {y}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: lengths");
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                assert_close(p, q, tol, &format!("{path}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let mut kx: Vec<_> = x.keys().collect();
            let mut ky: Vec<_> = y.keys().collect();
            kx.sort();
            ky.sort();
            assert_eq!(kx, ky, "{path}: keys");
            for k in kx {
                assert_close(&x[k], &y[k], tol, &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn every_compression_decodes_as_rosbags_does() {
    let text = std::fs::read_to_string(fixtures().join("expected.json")).unwrap();
    let expected: Value = serde_json::from_str(&text).unwrap();
    for comp in ["none", "bz2", "lz4"] {
        let bag = Bag::open(&fixtures().join(format!("{comp}.bag"))).unwrap();
        assert!(bag.chunks.len() > 3, "{comp}: the fixture should span several chunks");
        let got = json!({"messages": decode_all(&bag)});
        assert_close(&got, &expected, 1e-6, comp);
    }
}
