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
use dataset_schema::patch::PatchRect;
use dataset_schema::FrameRecord;
use image::{GrayImage, ImageBuffer, ImageFormat, ImageReader, Limits, RgbImage};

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

/// A frame's camera image decoded once, for each of its pairs, and as the lossless PNG the
/// export layout writes.
pub struct Original {
    pub pixels: RgbImage,
    pub png: Vec<u8>,
}

impl Original {
    pub fn decode(image: &[u8], what: &str) -> Result<Self, String> {
        let (img, _) = decode_image(image, what)?;
        let pixels = img.into_rgb8();
        Ok(Self { png: encode_png(&pixels, what)?, pixels })
    }

    pub fn size(&self) -> (u32, u32) {
        self.pixels.dimensions()
    }
}

fn encode_png<P: image::PixelWithColorType, C: std::ops::Deref<Target = [P::Subpixel]>>(img: &ImageBuffer<P, C>, what: &str) -> Result<Vec<u8>, String>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut png = Vec::new();
    img.write_to(&mut Cursor::new(&mut png), ImageFormat::Png).map_err(|e| format!("{what}: {e}"))?;
    Ok(png)
}

/// A pair's scenes as SPEC.md defines them: the edited scene is the original with the patch
/// pasted, the mask is the patch's mask on an otherwise empty frame.
pub struct PairPixels {
    pub edited: RgbImage,
    pub mask: GrayImage,
}

/// Decodes a pair's patch and mask (within the limits) and pastes them onto the original,
/// after checking that the patch lies inside the frame and both images are its size.
pub fn rebuild_pair(original: &RgbImage, rect: PatchRect, patch_png: &[u8], mask_png: &[u8], what: &str) -> Result<PairPixels, String> {
    let frame = original.dimensions();
    let decoded = |png: &[u8], part: &str| -> Result<image::DynamicImage, String> {
        let what = format!("{what} {part}");
        let (img, format) = decode_image(png, &what)?;
        if format != ImageFormat::Png {
            return Err(format!("{what} is {format:?}, expected PNG"));
        }
        rect.check(frame, (img.width(), img.height())).map_err(|e| format!("{what}: {e}"))?;
        Ok(img)
    };
    let patch = decoded(patch_png, "patch")?.into_rgb8();
    let mask = decoded(mask_png, "mask")?.into_luma8();
    let at = rect.on_frame(frame);
    let mut edited = original.clone();
    dataset_schema::patch::paste(&mut edited, frame.0, 3, &patch, at);
    let mask = GrayImage::from_raw(frame.0, frame.1, dataset_schema::patch::whole_mask(frame, &mask, at)).expect("whole_mask is the frame's size");
    Ok(PairPixels { edited, mask })
}

/// A pair that passed every rule of the export layout, with its whole-frame images encoded.
#[derive(Debug)]
pub struct CheckedPair {
    pub record: PairRecord,
    pub edited_png: Vec<u8>,
    pub mask_png: Vec<u8>,
}

/// Checks a pair before anything of it is written: its id and bag name have the SPEC's
/// form, its frame (when the source gives one) is the pair's own, and its patch and mask
/// are PNGs of the patch's size inside the original; then rebuilds its edited scene.
pub fn check_pair(record: PairRecord, frame: Option<&FrameRecord>, original: &Original, patch_png: &[u8], mask_png: &[u8]) -> Result<CheckedPair, String> {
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
    let what = format!("pair {}", record.pair.pair_id);
    let pixels = rebuild_pair(&original.pixels, record.pair.patch, patch_png, mask_png, &what)?;
    Ok(CheckedPair { edited_png: encode_png(&pixels.edited, &what)?, mask_png: encode_png(&pixels.mask, &what)?, record })
}

fn write_all(dir: &Path, files: &[(&str, &[u8])]) -> SalsaResult<PathBuf> {
    let io = |e: std::io::Error| SalsaError::Dataset { path: dir.to_owned(), what: e.to_string() };
    std::fs::create_dir_all(dir).map_err(io)?;
    for (name, bytes) in files {
        std::fs::write(dir.join(name), bytes).map_err(io)?;
    }
    Ok(dir.to_owned())
}

pub fn write_pair_dir(root: &Path, original: &Original, pair: &CheckedPair) -> SalsaResult<PathBuf> {
    let json = serde_json::to_string_pretty(&pair.record.to_json()).expect("json");
    let dir = root.join(&pair.record.pair.pair_id);
    write_all(&dir, &[("original.png", &original.png), ("edited.png", &pair.edited_png), ("mask.png", &pair.mask_png), ("pair.json", json.as_bytes())])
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

    fn rgb_png(w: u32, h: u32, v: u8) -> Vec<u8> {
        encode_png(&RgbImage::from_pixel(w, h, image::Rgb([v, v, v])), "x").unwrap()
    }

    #[test]
    fn pairs_with_bad_names_or_patches_are_refused() {
        let original = Original::decode(&rgb_png(8, 6, 10), "x").unwrap();
        let (patch, mask) = (rgb_png(3, 2, 200), encode_png(&GrayImage::from_pixel(3, 2, image::Luma([255])), "x").unwrap());
        let mut rec = PairRecord { bag: "a.bag".into(), frame_index: 1, ..Default::default() };
        rec.pair.pair_id = "0123456789abcdef0123".into();
        rec.pair.patch = PatchRect { x: 4, y: 3, width: 3, height: 2 };
        let ok = check_pair(rec.clone(), None, &original, &patch, &mask).unwrap();
        let (edited, _) = decode_image(&ok.edited_png, "x").unwrap();
        let edited = edited.into_rgb8();
        assert_eq!(edited.get_pixel(4, 3).0, [200; 3]);
        assert_eq!(edited.get_pixel(3, 3).0, [10; 3]);
        assert_eq!(edited.get_pixel(6, 4).0, [200; 3]);
        assert_eq!(edited.get_pixel(7, 5).0, [10; 3]);
        let mut outside = rec.clone();
        outside.pair.patch.x = 6;
        assert!(check_pair(outside, None, &original, &patch, &mask).unwrap_err().contains("inside"));
        assert!(check_pair(rec.clone(), None, &original, &rgb_png(4, 2, 0), &mask).unwrap_err().contains("4x2"));
        let other = FrameRecord { bag: "a.bag".into(), index: 2, ..Default::default() };
        assert!(check_pair(rec.clone(), Some(&other), &original, &patch, &mask).is_err());
        let mut climbing = rec.clone();
        climbing.pair.pair_id = "../../../../PPPPPPPP".into();
        assert!(check_pair(climbing, None, &original, &patch, &mask).unwrap_err().contains("is not a pair id"));
        let mut bag = rec;
        bag.bag = "../".into();
        assert!(check_pair(bag, None, &original, &patch, &mask).unwrap_err().contains("is not a bag name"));
    }
}
