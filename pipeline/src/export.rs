//! The export layout, shared by `salsa export` and `salsa fetch`: DIR/<pair_id>/ with
//! original.png, edited.png, mask.png and pair.json, and DIR/frames/<bag>/<index>/ with
//! image.<jpeg|png> and frame.json.
//!
//! Names that come from outside (a zenoh reply, a dataset file) become paths only once they
//! have the SPEC's form (`dataset_schema::names`), and images are written only once they
//! decode within `MAX_IMAGE_SIDE`: a hostile reply or file writes nothing, anywhere.

use std::io::Cursor;
use std::path::{Path, PathBuf};

use dataset_schema::names::{check_bag_name, check_pair_id};
use dataset_schema::pairs::PairRecord;
use dataset_schema::FrameRecord;
use image::{ImageFormat, ImageReader, Limits};

use crate::error::{SalsaError, SalsaResult};

/// Largest width or height of an image salsa decodes from outside: beyond SCAND's 1280x720 by
/// far, and small enough that a forged header cannot make it allocate gigabytes.
pub const MAX_IMAGE_SIDE: u32 = 8192;
const MAX_DECODED_BYTES: u64 = MAX_IMAGE_SIDE as u64 * MAX_IMAGE_SIDE as u64 * 4;

/// A decoder of in-memory image bytes.
type BytesReader<'a> = ImageReader<Cursor<&'a [u8]>>;

fn reader<'a>(bytes: &'a [u8], what: &str) -> Result<(BytesReader<'a>, ImageFormat), String> {
    let format = image::guess_format(bytes).map_err(|_| format!("{what} is not an image"))?;
    if !matches!(format, ImageFormat::Jpeg | ImageFormat::Png) {
        return Err(format!("{what} is {format:?}, expected JPEG or PNG"));
    }
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    let mut r = ImageReader::with_format(Cursor::new(bytes), format);
    r.limits(limits);
    Ok((r, format))
}

/// The size an image's header declares, within the limits (no pixels decoded).
pub fn image_size(bytes: &[u8], what: &str) -> Result<(u32, u32), String> {
    let (r, _) = reader(bytes, what)?;
    r.into_dimensions().map_err(|e| format!("{what}: {e}"))
}

/// The image decoded, within the limits.
pub fn decode_image(bytes: &[u8], what: &str) -> Result<(image::DynamicImage, ImageFormat), String> {
    let (r, format) = reader(bytes, what)?;
    Ok((r.decode().map_err(|e| format!("{what}: {e}"))?, format))
}

/// The camera image as a lossless PNG of the same pixels, and its size.
pub fn original_png(image: &[u8], what: &str) -> Result<(Vec<u8>, (u32, u32)), String> {
    let (img, _) = decode_image(image, what)?;
    let mut png = Vec::new();
    img.write_to(&mut Cursor::new(&mut png), ImageFormat::Png).map_err(|e| format!("{what}: {e}"))?;
    Ok((png, (img.width(), img.height())))
}

/// How thoroughly a pair's PNGs are checked: headers only (a dataset salsa wrote, whose
/// images its own build decoded), or decoded in full (bytes from the network).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageCheck {
    Headers,
    Decode,
}

/// A pair that passed every rule of the export layout, ready to be written.
#[derive(Debug)]
pub struct CheckedPair<'a> {
    pub record: PairRecord,
    pub original_png: &'a [u8],
    pub edited_png: &'a [u8],
    pub mask_png: &'a [u8],
}

/// Checks a pair before anything of it is written: its id and bag name have the SPEC's
/// form, its frame (when the source gives one) is the pair's own, and its edited image and
/// mask are PNGs of the original's size.
pub fn check_pair<'a>(
    record: PairRecord,
    frame: Option<&FrameRecord>,
    original: (&'a [u8], (u32, u32)),
    edited_png: &'a [u8],
    mask_png: &'a [u8],
    check: ImageCheck,
) -> Result<CheckedPair<'a>, String> {
    check_pair_id(&record.pair.pair_id).map_err(|e| e.to_string())?;
    check_bag_name(&record.bag).map_err(|e| e.to_string())?;
    if let Some(f) = frame {
        if (f.bag.as_str(), f.index) != (record.bag.as_str(), record.frame_index) {
            return Err(format!(
                "pair {} is of frame {} #{}, but comes with frame {} #{}",
                record.pair.pair_id, record.bag, record.frame_index, f.bag, f.index
            ));
        }
    }
    for (what, png) in [("edited image", edited_png), ("mask", mask_png)] {
        let what = format!("pair {} {what}", record.pair.pair_id);
        let size = match check {
            ImageCheck::Headers => image_size(png, &what)?,
            ImageCheck::Decode => {
                let (img, format) = decode_image(png, &what)?;
                if format != ImageFormat::Png {
                    return Err(format!("{what} is {format:?}, expected PNG"));
                }
                (img.width(), img.height())
            }
        };
        if size != original.1 {
            return Err(format!("{what} is {}x{}, the original {}x{}", size.0, size.1, original.1 .0, original.1 .1));
        }
    }
    Ok(CheckedPair { record, original_png: original.0, edited_png, mask_png })
}

fn write_all(dir: &Path, files: &[(&str, &[u8])]) -> SalsaResult<PathBuf> {
    let io = |e: std::io::Error| SalsaError::Dataset { path: dir.to_owned(), what: e.to_string() };
    std::fs::create_dir_all(dir).map_err(io)?;
    for (name, bytes) in files {
        std::fs::write(dir.join(name), bytes).map_err(io)?;
    }
    Ok(dir.to_owned())
}

pub fn write_pair_dir(root: &Path, pair: &CheckedPair<'_>) -> SalsaResult<PathBuf> {
    let json = serde_json::to_string_pretty(&pair.record.to_json()).expect("json");
    let dir = root.join(&pair.record.pair.pair_id);
    write_all(&dir, &[("original.png", pair.original_png), ("edited.png", pair.edited_png), ("mask.png", pair.mask_png), ("pair.json", json.as_bytes())])
}

/// Writes DIR/frames/<bag>/<index>/ after checking the bag name and decoding the image.
pub fn write_frame_dir(root: &Path, frame: &FrameRecord, image: &[u8]) -> Result<PathBuf, String> {
    check_bag_name(&frame.bag).map_err(|e| e.to_string())?;
    // The extension comes from the bytes, never from the sender's format string.
    let (_, format) = decode_image(image, &format!("frame {} #{} image", frame.bag, frame.index))?;
    let ext = if format == ImageFormat::Png { "png" } else { "jpeg" };
    let json = serde_json::to_string_pretty(&frame.to_json()).expect("json");
    let dir = root.join("frames").join(&frame.bag).join(frame.index.to_string());
    write_all(&dir, &[(&format!("image.{ext}"), image), ("frame.json", json.as_bytes())]).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        image::GrayImage::new(w, h).write_to(&mut Cursor::new(&mut out), ImageFormat::Png).unwrap();
        out
    }

    #[test]
    fn a_forged_size_is_refused_before_any_pixel_is_decoded() {
        let mut big = png(4, 4);
        // IHDR width and height (bytes 16..24) say 100000 x 100000.
        big[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        big[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        assert!(image_size(&big, "x").is_err());
        assert!(decode_image(&big, "x").is_err());
        assert_eq!(image_size(&png(5, 3), "x").unwrap(), (5, 3));
        assert!(decode_image(b"GIF89a....", "x").is_err());
    }

    #[test]
    fn pairs_with_bad_names_or_sizes_are_refused() {
        let (o, m) = (png(8, 6), png(8, 6));
        let mut rec = PairRecord { bag: "a.bag".into(), frame_index: 1, ..Default::default() };
        rec.pair.pair_id = "0123456789abcdef0123".into();
        assert!(check_pair(rec.clone(), None, (&o, (8, 6)), &m, &m, ImageCheck::Decode).is_ok());
        let small = png(4, 6);
        assert!(check_pair(rec.clone(), None, (&o, (8, 6)), &small, &m, ImageCheck::Headers).unwrap_err().contains("4x6"));
        let other = FrameRecord { bag: "a.bag".into(), index: 2, ..Default::default() };
        assert!(check_pair(rec.clone(), Some(&other), (&o, (8, 6)), &m, &m, ImageCheck::Headers).is_err());
        let mut climbing = rec.clone();
        climbing.pair.pair_id = "../../../../PPPPPPPP".into();
        assert!(check_pair(climbing, None, (&o, (8, 6)), &m, &m, ImageCheck::Headers).unwrap_err().contains("is not a pair id"));
        let mut bag = rec;
        bag.bag = "../".into();
        assert!(check_pair(bag, None, (&o, (8, 6)), &m, &m, ImageCheck::Headers).unwrap_err().contains("is not a bag name"));
    }
}
