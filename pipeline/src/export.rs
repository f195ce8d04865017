//! The export layout, shared by `salsa export` and `salsa fetch`: DIR/<pair_id>/ with
//! original.png, edited.png, mask.png and pair.json.

use std::path::{Path, PathBuf};

use dataset_schema::pairs::PairRecord;

use crate::error::{SalsaError, SalsaResult};

/// The camera JPEG as a lossless PNG of the same pixels.
pub fn jpeg_to_png(jpeg: &[u8], what: &str) -> SalsaResult<Vec<u8>> {
    let bad = |e: image::ImageError| SalsaError::Dataset { path: what.into(), what: e.to_string() };
    let img = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).map_err(bad)?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).map_err(bad)?;
    Ok(png)
}

pub fn write_pair_dir(root: &Path, record: &PairRecord, original_png: &[u8], edited_png: &[u8], mask_png: &[u8]) -> SalsaResult<PathBuf> {
    let dir = root.join(&record.pair.pair_id);
    let io = |e: std::io::Error| SalsaError::Dataset { path: dir.clone(), what: e.to_string() };
    std::fs::create_dir_all(&dir).map_err(io)?;
    std::fs::write(dir.join("original.png"), original_png).map_err(io)?;
    std::fs::write(dir.join("edited.png"), edited_png).map_err(io)?;
    std::fs::write(dir.join("mask.png"), mask_png).map_err(io)?;
    std::fs::write(dir.join("pair.json"), serde_json::to_string_pretty(&record.to_json()).expect("json")).map_err(io)?;
    Ok(dir)
}
