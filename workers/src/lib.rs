//! `salsa_workers._codec`: the dataset_schema codec for Python, so a worker decodes work
//! items and encodes results with the code the orchestrator uses. Records cross as dicts
//! whose keys are the Rust field names; byte fields are `bytes`.

use dataset_schema::patch::PatchRect;
use dataset_schema::work::{Boxes, CameraModel, NearbyImage, Pair, Person, PlacedObject, Verdict, WorkItem, WorkResult};
use dataset_schema::{FrameRecord, Waypoint};
use pyo3::exceptions::{PyKeyError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use pyo3::IntoPyObjectExt;

pyo3::create_exception!(_codec, SchemaError, PyValueError, "Bytes that do not decode as the named salsa record.");

fn schema_err(e: dataset_schema::SchemaError) -> PyErr {
    SchemaError::new_err(e.to_string())
}

/// Opening a dataset: a missing or incomplete one is FileNotFoundError, an unreadable file
/// OSError, a format this reader does not know or a damaged file SchemaError.
fn open_err(e: dataset_schema::SchemaError) -> PyErr {
    match e {
        dataset_schema::SchemaError::NotADataset { .. } => pyo3::exceptions::PyFileNotFoundError::new_err(e.to_string()),
        dataset_schema::SchemaError::Io { .. } => pyo3::exceptions::PyOSError::new_err(e.to_string()),
        other => schema_err(other),
    }
}

/// A Rust value as Python sees it, and back; `key` names the dict key in errors.
trait PyField: Sized {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>>;
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self>;
    /// The type in `_codec.pyi`.
    fn py_type() -> String;
    /// Hooks for a list of these (`uint8[]` overrides them to be `bytes`).
    fn list_to_py<'py>(values: &[Self], py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let list = PyList::empty(py);
        for v in values {
            list.append(v.to_py(py)?)?;
        }
        Ok(list.into_any())
    }
    fn list_from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Vec<Self>> {
        let list = v.cast::<PyList>().map_err(|_| PyValueError::new_err(format!("key {key:?}: expected a list")))?;
        list.iter().map(|x| Self::from_py(&x, key)).collect()
    }
    fn list_py_type() -> String {
        format!("list[{}]", Self::py_type())
    }
}

fn bad_key(key: &str, e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("key {key:?}: {e}"))
}

macro_rules! py_primitive {
    ($($t:ty => $py:literal),* $(,)?) => {$(
        impl PyField for $t {
            fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                self.clone().into_bound_py_any(py)
            }
            fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
                v.extract::<$t>().map_err(|e| bad_key(key, PyErr::from(e)))
            }
            fn py_type() -> String {
                $py.to_owned()
            }
        }
    )*};
}

py_primitive!(u32 => "int", i64 => "int", u64 => "int", f32 => "float", f64 => "float", bool => "bool", String => "str");

impl PyField for u8 {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.into_bound_py_any(py)
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        v.extract::<u8>().map_err(|e| bad_key(key, e))
    }
    fn py_type() -> String {
        "int".to_owned()
    }
    fn list_to_py<'py>(values: &[Self], py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyBytes::new(py, values).into_any())
    }
    fn list_from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Vec<Self>> {
        Ok(v.cast::<PyBytes>().map_err(|_| bad_key(key, "expected bytes"))?.as_bytes().to_vec())
    }
    fn list_py_type() -> String {
        "bytes".to_owned()
    }
}

impl<T: PyField> PyField for Vec<T> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        T::list_to_py(self, py)
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        T::list_from_py(v, key)
    }
    fn py_type() -> String {
        T::list_py_type()
    }
}

impl<T: PyField, const N: usize> PyField for [T; N] {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        T::list_to_py(self, py)
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        T::list_from_py(v, key)?.try_into().map_err(|v: Vec<T>| bad_key(key, format!("expected {N} values, got {}", v.len())))
    }
    fn py_type() -> String {
        T::list_py_type()
    }
}

/// A value a record may lack is None to Python.
impl<T: PyField> PyField for Option<T> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match self {
            Some(v) => v.to_py(py),
            None => Ok(py.None().into_bound(py)),
        }
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        if v.is_none() {
            Ok(None)
        } else {
            T::from_py(v, key).map(Some)
        }
    }
    fn py_type() -> String {
        format!("{} | None", T::py_type())
    }
}

/// A waypoint is `[x, y, yaw]` to Python, as trajectories are everywhere in the package.
impl PyField for Waypoint {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        [self.x, self.y, self.yaw].to_py(py)
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        let [x, y, yaw] = <[f64; 3]>::from_py(v, key)?;
        Ok(Waypoint::new(x, y, yaw))
    }
    fn py_type() -> String {
        "list[float]".to_owned()
    }
}

/// A patch's place is `(x, y, width, height)` to Python.
impl PyField for PatchRect {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        (self.x, self.y, self.width, self.height).into_bound_py_any(py)
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        let (x, y, width, height) = v.extract::<(u32, u32, u32, u32)>().map_err(|e| bad_key(key, e))?;
        Ok(PatchRect { x, y, width, height })
    }
    fn py_type() -> String {
        "tuple[int, int, int, int]".to_owned()
    }
}

impl PyField for Boxes {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.0.to_py(py)
    }
    fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
        Ok(Boxes(Vec::<[f64; 4]>::from_py(v, key)?))
    }
    fn py_type() -> String {
        "list[list[float]]".to_owned()
    }
}

/// The work records as dicts (keys: the declaration's field names, in its order) and as
/// `_codec.pyi` TypedDicts, from the declaration in dataset_schema's `work.rs`.
macro_rules! py_records {
    ($(
        $(#[doc = $doc:literal])*
        $(#[derive($($derive:ident),*)])?
        message $name:ident ($ros_name:literal, align $align:literal $(, $visitable:ident)?) {
            $(@const $const_line:literal $(# $const_comment:literal)?;)*
            $(
                $(#[doc = $field_doc:literal])*
                $field:ident : $ty:ty,
            )*
        }
    )*) => {
        $(
            impl PyField for $name {
                fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                    let d = PyDict::new(py);
                    $(d.set_item(dataset_schema::record::wire_name(stringify!($field)), PyField::to_py(&self.$field, py)?)?;)*
                    Ok(d.into_any())
                }
                fn from_py(v: &Bound<'_, PyAny>, key: &str) -> PyResult<Self> {
                    let d = v.cast::<PyDict>().map_err(|_| bad_key(key, concat!("expected a ", stringify!($name), " dict")))?;
                    let known: &[&str] = $name::FIELDS;
                    for k in d.keys() {
                        let k: String = k.extract()?;
                        if !known.contains(&k.as_str()) {
                            return Err(PyKeyError::new_err(format!("{}: unknown key {k:?}; the keys are {}", stringify!($name), known.join(", "))));
                        }
                    }
                    let record = $name {
                        $($field: {
                            let item = d.get_item(dataset_schema::record::wire_name(stringify!($field)))?
                                .ok_or_else(|| PyKeyError::new_err(format!("{}: missing key {:?}", stringify!($name), dataset_schema::record::wire_name(stringify!($field)))))?;
                            <$ty as PyField>::from_py(&item, dataset_schema::record::wire_name(stringify!($field)))?
                        },)*
                    };
                    dataset_schema::record::Invariants::check(&record).map_err(schema_err)?;
                    Ok(record)
                }
                fn py_type() -> String {
                    stringify!($name).to_owned()
                }
            }
        )*

        /// The TypedDicts of `_codec.pyi` for the work records.
        fn work_typed_dicts() -> String {
            let mut s = String::new();
            $(
                s.push_str(concat!("class ", stringify!($name), "(TypedDict):\n"));
                $(
                    let comment = dataset_schema::record::doc_text(&[$($field_doc),*]);
                    let line = format!("    {}: {}", dataset_schema::record::wire_name(stringify!($field)), <$ty as PyField>::py_type());
                    s.push_str(&if comment.is_empty() { format!("{line}\n") } else { format!("{line}  # {comment}\n") });
                )*
                s.push('\n');
            )*
            s
        }
    };
}

dataset_schema::work_records!(py_records);

/// The TypedDicts the work records are to Python, as `_codec.pyi` must hold them.
#[pyfunction]
fn typed_dict_stubs() -> String {
    work_typed_dicts()
}

#[pyfunction]
fn decode_work_item<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyAny>> {
    WorkItem::decode(data).map_err(schema_err)?.to_py(py)
}

#[pyfunction]
fn encode_work_item<'py>(py: Python<'py>, item: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyBytes>> {
    Ok(PyBytes::new(py, &WorkItem::from_py(item, "item")?.encode()))
}

#[pyfunction]
fn decode_work_result<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyAny>> {
    WorkResult::decode(data).map_err(schema_err)?.to_py(py)
}

#[pyfunction]
fn encode_work_result<'py>(py: Python<'py>, result: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyBytes>> {
    Ok(PyBytes::new(py, &WorkResult::from_py(result, "result")?.encode()))
}

/// A sensor body -> base_link rotation from roll, pitch, yaw (rad), row-major: the one
/// salsa's transforms and calibration use.
#[pyfunction]
fn mount_rotation(rpy: [f64; 3]) -> [[f64; 3]; 3] {
    dataset_schema::work::mount_rotation(rpy)
}

/// A `salsa_msgs/Frame` as the JSON object of `salsa inspect frames --json`, as a dict.
#[pyfunction]
fn decode_frame<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyAny>> {
    let f = FrameRecord::decode(data).map_err(schema_err)?;
    let json = f.to_json().to_string();
    py.import("json")?.call_method1("loads", (json,))
}

/// A dataset opened for reading, as `salsa serve` reads it: both files memory-mapped, every
/// record and image found through the MCAP indexes. Images are decoded to pixels in Rust, on
/// every core, without the GIL.
#[pyclass(frozen, module = "salsa_workers._codec")]
struct Dataset {
    #[pyo3(get)]
    path: String,
    ds: dataset_schema::Dataset,
    /// Frames in time order (stamp, bag, index), as `salsa inspect frames` lists them.
    frame_keys: Vec<(String, u32)>,
}

fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (v.to_string(),))
}

/// A decoded image handed to Python: its pixels and (height, width, channels).
type PyPixels = (Py<PyBytes>, (u32, u32, u8));

/// Decoded images: (pixels, height, width, channels).
type Pixels = (Vec<u8>, u32, u32, u8);

fn decode_image(data: &[u8], format: image::ImageFormat, what: &str) -> Result<Pixels, String> {
    let img = image::load_from_memory_with_format(data, format).map_err(|e| format!("{what}: {e}"))?;
    Ok(match img.color().channel_count() {
        1 => {
            let g = img.into_luma8();
            let (w, h) = g.dimensions();
            (g.into_raw(), h, w, 1)
        }
        _ => {
            let c = img.into_rgb8();
            let (w, h) = c.dimensions();
            (c.into_raw(), h, w, 3)
        }
    })
}

/// A frame's camera image decoded to RGB, for each of its pairs.
fn decode_original(ds: &dataset_schema::Dataset, key: &(String, u32)) -> Result<image::RgbImage, String> {
    let (_, jpeg) = ds.image(&ds.index().frames[key]).map_err(|e| e.to_string())?;
    let img = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).map_err(|e| format!("frame {} #{} image: {e}", key.0, key.1))?;
    Ok(img.into_rgb8())
}

/// A pair's patch and mask decoded, checked against its frame's size, with where they go.
struct DecodedPatch {
    patch: image::RgbImage,
    mask: image::GrayImage,
    at: dataset_schema::patch::PatchRect,
}

fn decode_patch(ds: &dataset_schema::Dataset, p: &dataset_schema::reader::PairEntry, frame: (u32, u32)) -> Result<DecodedPatch, String> {
    let id = &p.record.pair.pair_id;
    let (patch_png, mask_png) = ds.pair_images(p).map_err(|e| e.to_string())?;
    let load = |data: &[u8], what: &str| image::load_from_memory_with_format(data, image::ImageFormat::Png).map_err(|e| format!("pair {id} {what}: {e}"));
    let patch = load(patch_png, "patch")?.into_rgb8();
    let mask = load(mask_png, "mask")?.into_luma8();
    let rect = p.record.pair.patch;
    for (what, size) in [("patch", patch.dimensions()), ("mask", mask.dimensions())] {
        rect.check(frame, size).map_err(|e| format!("pair {id} {what}: {e}"))?;
    }
    Ok(DecodedPatch { patch, mask, at: rect.on_frame(frame) })
}

/// Runs `f` over `items` on every core; results in order.
fn parallel<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(items.len().max(1));
    let chunk = items.len().div_ceil(threads).max(1);
    std::thread::scope(|s| {
        let handles: Vec<_> = items.chunks(chunk).map(|c| s.spawn(|| c.iter().map(&f).collect::<Vec<R>>())).collect();
        handles.into_iter().flat_map(|h| h.join().expect("decoder thread")).collect()
    })
}

fn pixels_to_py(py: Python<'_>, p: Pixels) -> PyPixels {
    (PyBytes::new(py, &p.0).unbind(), (p.1, p.2, p.3))
}

#[pymethods]
impl Dataset {
    #[new]
    fn new(path: &str) -> PyResult<Self> {
        let ds = dataset_schema::Dataset::open(std::path::Path::new(path)).map_err(open_err)?;
        let frame_keys = ds.frames_in_time_order().into_iter().map(|f| (f.bag.clone(), f.index)).collect();
        Ok(Self { path: path.to_owned(), ds, frame_keys })
    }

    fn num_pairs(&self) -> usize {
        self.ds.index().pairs.len()
    }

    fn num_frames(&self) -> usize {
        self.ds.index().frames.len()
    }

    /// Frame keys (bag, index) in time order.
    fn frame_keys(&self) -> Vec<(String, u32)> {
        self.frame_keys.clone()
    }

    /// Pair ids in file order.
    fn pair_ids(&self) -> Vec<String> {
        self.ds.index().pairs.iter().map(|p| p.record.pair.pair_id.clone()).collect()
    }

    /// The position of a pair id; KeyError if the dataset has no such pair.
    fn pair_index(&self, pair_id: &str) -> PyResult<usize> {
        self.ds.index().pair_by_id.get(pair_id).copied().ok_or_else(|| PyKeyError::new_err(format!("no pair {pair_id:?} in {}", self.path)))
    }

    /// The pair's metadata (the fields of `salsa inspect pairs`).
    fn pair_meta<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyAny>> {
        let p = self.ds.index().pairs.get(i).ok_or_else(|| pyo3::exceptions::PyIndexError::new_err(format!("pair {i} of {}", self.ds.index().pairs.len())))?;
        json_to_py(py, &p.record.to_json())
    }

    /// The frame's record (the fields of `salsa inspect frames`, without `people`).
    fn frame_meta<'py>(&self, py: Python<'py>, bag: &str, index: u32) -> PyResult<Bound<'py, PyAny>> {
        let f = self.ds.index().frames.get(&(bag.to_owned(), index)).ok_or_else(|| PyKeyError::new_err(format!("no frame {bag} #{index} in {}", self.path)))?;
        json_to_py(py, &f.record.to_json())
    }

    /// The frame's camera image, bytes as stored (JPEG in SCAND), and its format.
    fn frame_raw<'py>(&self, py: Python<'py>, bag: &str, index: u32) -> PyResult<(String, Bound<'py, PyBytes>)> {
        let f = self.ds.index().frames.get(&(bag.to_owned(), index)).ok_or_else(|| PyKeyError::new_err(format!("no frame {bag} #{index} in {}", self.path)))?;
        let (format, data) = self.ds.image(f).map_err(schema_err)?;
        Ok((format.to_owned(), PyBytes::new(py, data)))
    }

    /// The frame's odometry pose (x, y, yaw) in the odometry frame, at its stamp.
    fn frame_pose(&self, bag: &str, index: u32) -> PyResult<(f64, f64, f64)> {
        let f = self.ds.index().frames.get(&(bag.to_owned(), index)).ok_or_else(|| PyKeyError::new_err(format!("no frame {bag} #{index} in {}", self.path)))?;
        let p = &f.record.pose;
        Ok((p.x, p.y, p.yaw))
    }

    /// The frame's people (detections and their relevance decisions), or None when the
    /// dataset is not built.
    fn frame_people<'py>(&self, py: Python<'py>, bag: &str, index: u32) -> PyResult<Option<Bound<'py, PyAny>>> {
        let f = self.ds.index().frames.get(&(bag.to_owned(), index)).ok_or_else(|| PyKeyError::new_err(format!("no frame {bag} #{index} in {}", self.path)))?;
        let Some(p) = self.ds.people(f).map_err(schema_err)? else { return Ok(None) };
        Ok(Some(p.people.to_py(py)?))
    }

    /// Indices of the pairs that match every filter given.
    #[pyo3(signature = (kind=None, category=None, attribute=None, tier=None, bag=None))]
    fn filter(&self, kind: Option<&str>, category: Option<&str>, attribute: Option<&str>, tier: Option<&str>, bag: Option<&str>) -> Vec<usize> {
        self.ds
            .pairs()
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                let pair = &p.record.pair;
                kind.is_none_or(|k| pair.kind == k)
                    && category.is_none_or(|c| pair.category == c)
                    && attribute.is_none_or(|a| pair.attributes.iter().any(|x| x == a))
                    && bag.is_none_or(|b| p.record.bag == b)
                    && tier.is_none_or(|t| self.ds.index().frame_of(p).record.tier.map_or("unknown", |x| x.as_str()) == t)
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// The pixels of pairs: per index (original RGB, edited RGB, mask), each as (bytes,
    /// (height, width, channels)), decoded on every core; the edited scene and the mask are
    /// the patch pasted onto the original and onto an empty frame (SPEC.md, "Pairs").
    #[allow(clippy::type_complexity)]
    fn pair_pixels(&self, py: Python<'_>, indices: Vec<usize>) -> PyResult<Vec<[PyPixels; 3]>> {
        let n = self.ds.index().pairs.len();
        if let Some(bad) = indices.iter().find(|i| **i >= n) {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!("pair {bad} of {n}")));
        }
        let ds = &self.ds;
        let frame_key = |i: usize| ds.index().frame_of(&ds.pairs()[i]).key();
        // The pairs of one frame share its original: each frame is decoded once, and its
        // pixels are handed to Python once (read-only arrays over the same bytes).
        let keys: Vec<(String, u32)> = indices.iter().map(|&i| frame_key(i)).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let (originals, patches) = py.detach(|| {
            let originals: Vec<Result<image::RgbImage, String>> = parallel(&keys, |k| decode_original(ds, k));
            let sizes: std::collections::BTreeMap<&(String, u32), (u32, u32)> =
                keys.iter().zip(&originals).filter_map(|(k, o)| Some((k, o.as_ref().ok()?.dimensions()))).collect();
            let patches: Vec<Result<DecodedPatch, String>> = parallel(&indices, |&i| match sizes.get(&frame_key(i)) {
                Some(&size) => decode_patch(ds, &ds.pairs()[i], size),
                None => Err(String::new()), // the frame's own error is reported
            });
            (originals, patches)
        });
        let mut shared = std::collections::BTreeMap::new();
        for (k, o) in keys.iter().zip(originals) {
            let o = o.map_err(SchemaError::new_err)?;
            shared.insert(k.clone(), o);
        }
        let mut out = Vec::with_capacity(indices.len());
        let mut as_py: std::collections::BTreeMap<(String, u32), Py<PyBytes>> = std::collections::BTreeMap::new();
        for (&i, patch) in indices.iter().zip(patches) {
            let key = frame_key(i);
            let original = &shared[&key];
            let d = patch.map_err(SchemaError::new_err)?;
            let (w, h) = original.dimensions();
            let o = as_py.entry(key).or_insert_with(|| PyBytes::new(py, original.as_raw()).unbind()).clone_ref(py);
            let edited = PyBytes::new_with(py, original.as_raw().len(), |buf| {
                buf.copy_from_slice(original.as_raw());
                dataset_schema::patch::paste(buf, w, 3, &d.patch, d.at);
                Ok(())
            })?;
            let mask = PyBytes::new_with(py, w as usize * h as usize, |buf| {
                dataset_schema::patch::paste(buf, w, 1, &d.mask, d.at);
                Ok(())
            })?;
            out.push([(o, (h, w, 3)), (edited.unbind(), (h, w, 3)), (mask.unbind(), (h, w, 1))]);
        }
        Ok(out)
    }

    /// A pair's stored bytes, undecoded: (original JPEG, patch PNG, mask PNG); the pair's
    /// `patch` says where the patch lies (none: a 1.x pair, whose patch is the whole frame).
    fn pair_raw<'py>(&self, py: Python<'py>, i: usize) -> PyResult<(Bound<'py, PyBytes>, Bound<'py, PyBytes>, Bound<'py, PyBytes>)> {
        let p = self.ds.index().pairs.get(i).ok_or_else(|| pyo3::exceptions::PyIndexError::new_err(format!("pair {i} of {}", self.ds.index().pairs.len())))?;
        let (_, original) = self.ds.image(self.ds.frame_of(p)).map_err(schema_err)?;
        let (edited, mask) = self.ds.pair_images(p).map_err(schema_err)?;
        Ok((PyBytes::new(py, original), PyBytes::new(py, edited), PyBytes::new(py, mask)))
    }

    /// The camera images of frames as RGB pixels, (bytes, (height, width, 3)) each.
    fn frame_pixels(&self, py: Python<'_>, keys: Vec<(String, u32)>) -> PyResult<Vec<PyPixels>> {
        for k in &keys {
            if !self.ds.index().frames.contains_key(k) {
                return Err(PyKeyError::new_err(format!("no frame {} #{} in {}", k.0, k.1, self.path)));
            }
        }
        let decoded = py.detach(|| {
            parallel(&keys, |k| -> Result<Pixels, String> {
                let f = &self.ds.index().frames[k];
                let (_, jpeg) = self.ds.image(f).map_err(|e| e.to_string())?;
                decode_image(jpeg, image::ImageFormat::Jpeg, &format!("frame {} #{}", k.0, k.1))
            })
        });
        decoded.into_iter().map(|r| Ok(pixels_to_py(py, r.map_err(SchemaError::new_err)?))).collect()
    }
}

/// Raises SchemaError unless `name` is a bag name of the SPEC's form ("Names"): one path
/// component, so that it may name a folder.
#[pyfunction]
fn check_bag_name(name: &str) -> PyResult<()> {
    dataset_schema::names::check_bag_name(name).map(|_| ()).map_err(schema_err)
}

/// Raises SchemaError unless `id` is a pair id of the SPEC's form (20 lowercase hex digits).
#[pyfunction]
fn check_pair_id(id: &str) -> PyResult<()> {
    dataset_schema::names::check_pair_id(id).map(|_| ()).map_err(schema_err)
}

/// The seed of one variant's randomness (SPEC.md, "Pairs").
#[pyfunction]
fn derive_seed(dataset_seed: u64, bag: &str, frame_index: u32, variant: &str) -> u64 {
    dataset_schema::names::derive_seed(dataset_seed, bag, frame_index, variant)
}

/// A pair's id (SPEC.md, "Pairs"); `backends_json` as the result carries it.
#[pyfunction]
fn pair_id(bag: &str, frame_index: u32, stamp_ns: i64, variant: &str, dataset_seed: u64, backends_json: &str) -> PyResult<String> {
    let parts = dataset_schema::names::backend_parts(backends_json).map_err(schema_err)?;
    Ok(dataset_schema::names::pair_id(bag, frame_index, stamp_ns, variant, dataset_seed, &parts))
}

/// A `salsa serve` pair reply: {"meta": the pair's fields as in `salsa inspect pairs`,
/// "frame": its frame's fields, "original_format", "original", "patch_png", "mask_png"}; the
/// patch lies where `meta["patch"]` says (None: a 1.x pair, whose patch is the whole frame).
#[pyfunction]
fn decode_pair_bundle<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let b = dataset_schema::bundle::PairBundle::decode(data).map_err(schema_err)?;
    let rec = dataset_schema::pairs::PairRecord::decode(&b.pair).map_err(schema_err)?;
    let frame = FrameRecord::decode(&b.frame).map_err(schema_err)?;
    let d = PyDict::new(py);
    d.set_item("meta", json_to_py(py, &rec.to_json())?)?;
    d.set_item("frame", json_to_py(py, &frame.to_json())?)?;
    d.set_item("original_format", b.original_format)?;
    d.set_item("original", PyBytes::new(py, &b.original))?;
    d.set_item("patch_png", PyBytes::new(py, &b.patch_png))?;
    d.set_item("mask_png", PyBytes::new(py, &b.mask_png))?;
    Ok(d)
}

/// A `salsa serve` frame reply: {"frame", "image_format", "image", "people" (list or None)}.
#[pyfunction]
fn decode_frame_bundle<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let b = dataset_schema::bundle::FrameBundle::decode(data).map_err(schema_err)?;
    let frame = FrameRecord::decode(&b.frame).map_err(schema_err)?;
    let d = PyDict::new(py);
    d.set_item("frame", json_to_py(py, &frame.to_json())?)?;
    d.set_item("image_format", b.image_format)?;
    d.set_item("image", PyBytes::new(py, &b.image))?;
    if b.people.is_empty() {
        d.set_item("people", py.None())?;
    } else {
        let p = dataset_schema::pairs::FramePeople::decode(&b.people).map_err(schema_err)?;
        d.set_item("people", p.people.to_py(py)?)?;
    }
    Ok(d)
}

#[pymodule]
mod _codec {
    #[pymodule_export]
    use super::{
        check_bag_name, check_pair_id, decode_frame, decode_frame_bundle, decode_pair_bundle, decode_work_item, decode_work_result, derive_seed,
        encode_work_item, encode_work_result, mount_rotation, pair_id, typed_dict_stubs, Dataset, SchemaError,
    };

    /// The work records' schemas, generated from their declaration.
    #[pymodule_init]
    fn init(m: &pyo3::Bound<'_, pyo3::types::PyModule>) -> pyo3::PyResult<()> {
        use dataset_schema::record::Message;
        use pyo3::types::PyModuleMethods;
        m.add("WORK_ITEM_SCHEMA", dataset_schema::work::WorkItem::schema())?;
        m.add("WORK_RESULT_SCHEMA", dataset_schema::work::WorkResult::schema())?;
        m.add("PERSON_KEYS", dataset_schema::work::Person::FIELDS.to_vec())?;
        m.add("PAIR_KEYS", dataset_schema::work::Pair::FIELDS.to_vec())?;
        Ok(())
    }

    #[pymodule_export]
    const FORMAT_VERSION: &str = dataset_schema::FORMAT_VERSION;
    #[pymodule_export]
    const OBJECT_CATEGORIES: [&str; 7] = dataset_schema::definitions::OBJECT_CATEGORIES;
    #[pymodule_export]
    const PAIR_KINDS: [&str; 3] = dataset_schema::definitions::PAIR_KINDS;
    #[pymodule_export]
    const CONTRASTS: [&str; 3] = dataset_schema::definitions::CONTRASTS;
    #[pymodule_export]
    const STATUS_NAMES: [&str; 4] = dataset_schema::definitions::STATUS_NAMES;
    #[pymodule_export]
    const MIN_PSNR_OUTSIDE_DB: f64 = dataset_schema::definitions::MIN_PSNR_OUTSIDE_DB;
    #[pymodule_export]
    const PSNR_IDENTICAL_DB: f64 = dataset_schema::definitions::PSNR_IDENTICAL_DB;
    #[pymodule_export]
    const VERIFY_DILATE_PX: u32 = dataset_schema::definitions::VERIFY_DILATE_PX;
    #[pymodule_export]
    const VERIFY_SCORE: f64 = dataset_schema::definitions::VERIFY_SCORE;
    #[pymodule_export]
    const VERIFY_IOU: f64 = dataset_schema::definitions::VERIFY_IOU;
    #[pymodule_export]
    const PERSON_EDGE_PX: u32 = dataset_schema::definitions::PERSON_EDGE_PX;
    #[pymodule_export]
    const BYSTANDER_MARGIN_PX: u32 = dataset_schema::definitions::BYSTANDER_MARGIN_PX;
    #[pymodule_export]
    const BYSTANDER_IOU: f64 = dataset_schema::definitions::BYSTANDER_IOU;
    #[pymodule_export]
    const DROP_REASONS: [&str; dataset_schema::definitions::DROP_REASONS.len()] = dataset_schema::definitions::DROP_REASONS;
    #[pymodule_export]
    const RELEVANCE_REASONS: [&str; dataset_schema::definitions::RELEVANCE_REASONS.len()] = dataset_schema::definitions::RELEVANCE_REASONS;
    #[pymodule_export]
    const PLACEMENTS: [&str; dataset_schema::definitions::PLACEMENTS.len()] = dataset_schema::definitions::PLACEMENTS;
    #[pymodule_export]
    const GROUND_SOURCES: [&str; 2] = dataset_schema::definitions::GROUND_SOURCES;
    #[pymodule_export]
    const CONTACT_SOURCES: [&str; 3] = dataset_schema::definitions::CONTACT_SOURCES;
    #[pymodule_export]
    const JUDGE_ROLES: [&str; 3] = dataset_schema::definitions::JUDGE_ROLES;
    #[pymodule_export]
    const INTRINSICS_SOURCES: [&str; 4] = dataset_schema::definitions::INTRINSICS_SOURCES;
    #[pymodule_export]
    const MOUNT_SOURCES: [&str; 3] = dataset_schema::definitions::MOUNT_SOURCES;
    #[pymodule_export]
    const IDENTITY_MISMATCH: &str = dataset_schema::definitions::IDENTITY_MISMATCH;
    #[pymodule_export]
    const HEARTBEAT_SECS: f64 = dataset_schema::definitions::HEARTBEAT_SECS;
    #[pymodule_export]
    const ZENOH_SESSION_SETTINGS: [(&str, &str); 2] = dataset_schema::definitions::ZENOH_SESSION_SETTINGS;
    #[pymodule_export]
    const ROBOT_PROFILES_TOML: &str = dataset_schema::ROBOT_PROFILES_TOML;
    /// The project's prompts/ as shipped in the wheel (salsa_workers.models.editor.Prompts).
    #[pymodule_export]
    const PROMPTS_OBJECTS_TOML: &str = include_str!("../../prompts/objects.toml");
    #[pymodule_export]
    const PROMPTS_APPEARANCE_TOML: &str = include_str!("../../prompts/appearance.toml");
}
