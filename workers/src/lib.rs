//! `salsa_workers._codec`: the dataset_schema codec for Python, so a worker decodes work
//! items and encodes results with the code the orchestrator uses. Records cross as dicts
//! whose keys are the Rust field names; byte fields are `bytes`.

use dataset_schema::work::{CameraModel, Pair, WorkItem, WorkResult};
use dataset_schema::{FrameRecord, Waypoint, WAYPOINTS};
use pyo3::exceptions::{PyKeyError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};

pyo3::create_exception!(_codec, SchemaError, PyValueError, "Bytes that do not decode as the named salsa record.");

fn schema_err(e: dataset_schema::SchemaError) -> PyErr {
    SchemaError::new_err(e.to_string())
}

fn field<'py>(d: &Bound<'py, PyDict>, k: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(k)?.ok_or_else(|| PyKeyError::new_err(format!("missing key {k:?}")))
}

fn get<'py, T: for<'a> FromPyObject<'a, 'py>>(d: &Bound<'py, PyDict>, k: &str) -> PyResult<T> {
    field(d, k)?.extract::<T>().map_err(|e| {
        let e: PyErr = e.into();
        PyValueError::new_err(format!("key {k:?}: {e}"))
    })
}

fn get_bytes(d: &Bound<'_, PyDict>, k: &str) -> PyResult<Vec<u8>> {
    let v = field(d, k)?;
    let b = v.cast::<PyBytes>().map_err(|_| PyValueError::new_err(format!("key {k:?}: expected bytes")))?;
    Ok(b.as_bytes().to_vec())
}

fn waypoints_from(v: Vec<Vec<f64>>, k: &str) -> PyResult<[Waypoint; WAYPOINTS]> {
    if v.len() != WAYPOINTS || v.iter().any(|w| w.len() != 3) {
        return Err(PyValueError::new_err(format!("key {k:?}: expected {WAYPOINTS} x [x, y, yaw]")));
    }
    Ok(std::array::from_fn(|i| Waypoint::new(v[i][0], v[i][1], v[i][2])))
}

fn waypoints_to(w: &[Waypoint; WAYPOINTS]) -> Vec<[f64; 3]> {
    w.iter().map(|p| [p.x, p.y, p.yaw]).collect()
}

#[pyfunction]
fn decode_work_item<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let i = WorkItem::decode(data).map_err(schema_err)?;
    let d = PyDict::new(py);
    d.set_item("item_id", i.item_id)?;
    d.set_item("bag", i.bag)?;
    d.set_item("frame_index", i.frame_index)?;
    d.set_item("stamp_ns", i.stamp_ns)?;
    d.set_item("dataset_seed", i.dataset_seed)?;
    d.set_item("waypoints", waypoints_to(&i.waypoints))?;
    let c = PyDict::new(py);
    let m = &i.camera;
    c.set_item("width", m.width)?;
    c.set_item("height", m.height)?;
    c.set_item("fx", m.fx)?;
    c.set_item("fy", m.fy)?;
    c.set_item("cx", m.cx)?;
    c.set_item("cy", m.cy)?;
    c.set_item("mount_xyz", m.mount_xyz.to_vec())?;
    c.set_item("mount_rpy", m.mount_rpy.to_vec())?;
    c.set_item("base_height_m", m.base_height_m)?;
    d.set_item("camera", c)?;
    d.set_item("image_format", i.image_format)?;
    d.set_item("image", PyBytes::new(py, &i.image))?;
    d.set_item("options_json", i.options_json)?;
    Ok(d)
}

#[pyfunction]
fn encode_work_item<'py>(py: Python<'py>, item: &Bound<'py, PyDict>) -> PyResult<Bound<'py, PyBytes>> {
    let c = field(item, "camera")?;
    let c = c.cast::<PyDict>().map_err(|_| PyValueError::new_err("key \"camera\": expected a dict"))?;
    let xyz: Vec<f64> = get(c, "mount_xyz")?;
    let rpy: Vec<f64> = get(c, "mount_rpy")?;
    if xyz.len() != 3 || rpy.len() != 3 {
        return Err(PyValueError::new_err("camera mount_xyz and mount_rpy take 3 values each"));
    }
    let i = WorkItem {
        item_id: get(item, "item_id")?,
        bag: get(item, "bag")?,
        frame_index: get(item, "frame_index")?,
        stamp_ns: get(item, "stamp_ns")?,
        dataset_seed: get(item, "dataset_seed")?,
        waypoints: waypoints_from(get(item, "waypoints")?, "waypoints")?,
        camera: CameraModel {
            width: get(c, "width")?,
            height: get(c, "height")?,
            fx: get(c, "fx")?,
            fy: get(c, "fy")?,
            cx: get(c, "cx")?,
            cy: get(c, "cy")?,
            mount_xyz: [xyz[0], xyz[1], xyz[2]],
            mount_rpy: [rpy[0], rpy[1], rpy[2]],
            base_height_m: get(c, "base_height_m")?,
        },
        image_format: get(item, "image_format")?,
        image: get_bytes(item, "image")?,
        options_json: get(item, "options_json")?,
    };
    Ok(PyBytes::new(py, &i.encode()))
}

fn pair_to<'py>(py: Python<'py>, p: &Pair) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("pair_id", &p.pair_id)?;
    d.set_item("variant", &p.variant)?;
    d.set_item("kind", &p.kind)?;
    d.set_item("category", &p.category)?;
    d.set_item("attributes", &p.attributes)?;
    d.set_item("contrast", &p.contrast)?;
    d.set_item("boxes", p.boxes.chunks(4).map(|b| b.to_vec()).collect::<Vec<_>>())?;
    d.set_item("path_distance", &p.path_distance)?;
    d.set_item("saliency_person", p.saliency_person)?;
    d.set_item("saliency_edited", p.saliency_edited)?;
    d.set_item("prompt_id", &p.prompt_id)?;
    d.set_item("prompt_version", &p.prompt_version)?;
    d.set_item("seed", p.seed)?;
    d.set_item("psnr_outside_mask", p.psnr_outside_mask)?;
    d.set_item("verified", p.verified)?;
    d.set_item("drop_reason", &p.drop_reason)?;
    d.set_item("edited_png", PyBytes::new(py, &p.edited_png))?;
    d.set_item("mask_png", PyBytes::new(py, &p.mask_png))?;
    Ok(d)
}

fn pair_from(d: &Bound<'_, PyDict>) -> PyResult<Pair> {
    let boxes: Vec<Vec<f64>> = get(d, "boxes")?;
    if boxes.iter().any(|b| b.len() != 4) {
        return Err(PyValueError::new_err("key \"boxes\": expected [x0, y0, x1, y1] each"));
    }
    Ok(Pair {
        pair_id: get(d, "pair_id")?,
        variant: get(d, "variant")?,
        kind: get(d, "kind")?,
        category: get(d, "category")?,
        attributes: get(d, "attributes")?,
        contrast: get(d, "contrast")?,
        boxes: boxes.concat(),
        path_distance: get(d, "path_distance")?,
        saliency_person: get(d, "saliency_person")?,
        saliency_edited: get(d, "saliency_edited")?,
        prompt_id: get(d, "prompt_id")?,
        prompt_version: get(d, "prompt_version")?,
        seed: get(d, "seed")?,
        psnr_outside_mask: get(d, "psnr_outside_mask")?,
        verified: get(d, "verified")?,
        drop_reason: get(d, "drop_reason")?,
        edited_png: get_bytes(d, "edited_png")?,
        mask_png: get_bytes(d, "mask_png")?,
    })
}

#[pyfunction]
fn decode_work_result<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let r = WorkResult::decode(data).map_err(schema_err)?;
    let d = PyDict::new(py);
    d.set_item("item_id", &r.item_id)?;
    d.set_item("worker_id", &r.worker_id)?;
    d.set_item("status", r.status)?;
    d.set_item("reason", &r.reason)?;
    d.set_item("people_json", &r.people_json)?;
    d.set_item("backends_json", &r.backends_json)?;
    d.set_item("timings_json", &r.timings_json)?;
    let pairs = PyList::empty(py);
    for p in &r.pairs {
        pairs.append(pair_to(py, p)?)?;
    }
    d.set_item("pairs", pairs)?;
    Ok(d)
}

#[pyfunction]
fn encode_work_result<'py>(py: Python<'py>, result: &Bound<'py, PyDict>) -> PyResult<Bound<'py, PyBytes>> {
    let status: u8 = get(result, "status")?;
    if status > dataset_schema::work::STATUS_ERROR {
        return Err(PyValueError::new_err(format!("key \"status\": {status} is not 0..3")));
    }
    let list = field(result, "pairs")?;
    let list = list.cast::<PyList>().map_err(|_| PyValueError::new_err("key \"pairs\": expected a list"))?;
    let mut pairs = Vec::with_capacity(list.len());
    for p in list.iter() {
        let p = p.cast::<PyDict>().map_err(|_| PyValueError::new_err("key \"pairs\": expected dicts"))?.clone();
        pairs.push(pair_from(&p)?);
    }
    let r = WorkResult {
        item_id: get(result, "item_id")?,
        worker_id: get(result, "worker_id")?,
        status,
        reason: get(result, "reason")?,
        people_json: get(result, "people_json")?,
        backends_json: get(result, "backends_json")?,
        timings_json: get(result, "timings_json")?,
        pairs,
    };
    Ok(PyBytes::new(py, &r.encode()))
}

/// A `salsa_msgs/Frame` as the JSON object of `salsa inspect frames --json`, as a dict.
#[pyfunction]
fn decode_frame<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyAny>> {
    let f = FrameRecord::decode(data).map_err(schema_err)?;
    let json = f.to_json().to_string();
    py.import("json")?.call_method1("loads", (json,))
}

#[pymodule]
mod _codec {
    #[pymodule_export]
    use super::{decode_frame, decode_work_item, decode_work_result, encode_work_item, encode_work_result, SchemaError};

    #[pymodule_export]
    const FORMAT_VERSION: &str = dataset_schema::FORMAT_VERSION;
    #[pymodule_export]
    const WORK_ITEM_SCHEMA: &str = dataset_schema::work::WORK_ITEM_SCHEMA;
    #[pymodule_export]
    const WORK_RESULT_SCHEMA: &str = dataset_schema::work::WORK_RESULT_SCHEMA;
}
