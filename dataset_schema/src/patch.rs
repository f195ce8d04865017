//! An edit stored as a patch (SPEC.md, "Pairs", format 2.0): the rectangle of the frame that
//! holds every pixel the edit changed, its pixels and the mask over it. The edited scene is
//! the frame's image, decoded, with the patch pasted: so original and edited agree outside
//! the patch exactly, whichever JPEG decoder a reader uses. Pixels here are row-major bytes,
//! `channels` a pixel, so that every reader (Rust, the Python extension) rebuilds them with
//! the same code without this crate decoding images.

use serde::Serialize;

crate::ros1_records! {
    /// Where a patch lies in its frame, in pixels. A record of format 1.x has none (all
    /// zero): its stored image is the whole frame.
    #[derive(Copy, Eq, Serialize)]
    message PatchRect ("salsa_msgs/PatchRect", align 0) {
        x: u32,
        y: u32,
        width: u32,
        height: u32,
    }
}

impl crate::record::Invariants for PatchRect {}
impl crate::record::Stored for PatchRect {}

impl PatchRect {
    pub fn whole(width: u32, height: u32) -> Self {
        Self { x: 0, y: 0, width, height }
    }

    /// The rectangle a stored image covers on a frame of this size: its own, or the whole
    /// frame for a 1.x record.
    pub fn on_frame(self, frame: (u32, u32)) -> Self {
        if self.width == 0 && self.height == 0 && self.x == 0 && self.y == 0 {
            Self::whole(frame.0, frame.1)
        } else {
            self
        }
    }

    pub fn is_whole(&self, frame: (u32, u32)) -> bool {
        self.on_frame(frame) == Self::whole(frame.0, frame.1)
    }

    /// Checks that the rectangle is not empty, lies inside the frame, and is the size of the
    /// image stored for it.
    pub fn check(&self, frame: (u32, u32), stored: (u32, u32)) -> Result<(), String> {
        let r = self.on_frame(frame);
        if r.width == 0 || r.height == 0 {
            return Err(format!("patch {r} is empty"));
        }
        if r.x as u64 + r.width as u64 > frame.0 as u64 || r.y as u64 + r.height as u64 > frame.1 as u64 {
            return Err(format!("patch {r} does not lie inside the {}x{} frame", frame.0, frame.1));
        }
        if (r.width, r.height) != stored {
            return Err(format!("patch {r} comes with a {}x{} image", stored.0, stored.1));
        }
        Ok(())
    }
}

impl std::fmt::Display for PatchRect {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{} at ({}, {})", self.width, self.height, self.x, self.y)
    }
}

/// Pastes `patch` (rect's size, `channels` bytes a pixel) into `frame` (frame_width wide, the
/// same channels) at the rectangle. The rectangle must have passed `PatchRect::check`.
pub fn paste(frame: &mut [u8], frame_width: u32, channels: usize, patch: &[u8], rect: PatchRect) {
    let row = rect.width as usize * channels;
    let stride = frame_width as usize * channels;
    for (i, src) in patch.chunks_exact(row).take(rect.height as usize).enumerate() {
        let start = (rect.y as usize + i) * stride + rect.x as usize * channels;
        frame[start..start + row].copy_from_slice(src);
    }
}

/// The edit mask over the whole frame (0 outside the patch) from the mask over the patch.
pub fn whole_mask(frame: (u32, u32), mask: &[u8], rect: PatchRect) -> Vec<u8> {
    let mut out = vec![0u8; frame.0 as usize * frame.1 as usize];
    paste(&mut out, frame.0, 1, mask, rect);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_patch_lands_where_its_rectangle_says() {
        let mut frame = vec![0u8; 5 * 4 * 3];
        let rect = PatchRect { x: 1, y: 2, width: 3, height: 2 };
        let patch: Vec<u8> = (1..=18).collect();
        paste(&mut frame, 5, 3, &patch, rect);
        // Row 2, columns 1..4, then row 3; everything else untouched.
        assert_eq!(&frame[(2 * 5 + 1) * 3..(2 * 5 + 4) * 3], &patch[..9]);
        assert_eq!(&frame[(3 * 5 + 1) * 3..(3 * 5 + 4) * 3], &patch[9..]);
        assert_eq!(frame.iter().filter(|&&v| v != 0).count(), 18);
        assert_eq!(whole_mask((5, 4), &[255; 6], rect).iter().filter(|&&v| v == 255).count(), 6);
    }

    #[test]
    fn rectangles_outside_the_frame_or_of_another_size_are_refused() {
        let r = PatchRect { x: 4, y: 0, width: 3, height: 2 };
        assert!(r.check((6, 4), (3, 2)).unwrap_err().contains("inside"));
        let r = PatchRect { x: 1, y: 1, width: 3, height: 2 };
        assert!(r.check((6, 4), (3, 2)).is_ok());
        assert!(r.check((6, 4), (2, 3)).unwrap_err().contains("2x3"));
        let huge = PatchRect { x: u32::MAX, y: 0, width: 2, height: 1 };
        assert!(huge.check((6, 4), (2, 1)).is_err());
        // A 1.x record: the stored image is the whole frame.
        assert!(PatchRect::default().check((6, 4), (6, 4)).is_ok());
        assert!(PatchRect::default().check((6, 4), (6, 3)).is_err());
    }
}
