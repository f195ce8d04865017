//! How detectable an edit is from its image statistics alone (SPEC.md, "Pairs"): the noise
//! and the sharpness inside the edit mask against a ring around it, measured on the rebuilt
//! edited scene. The estimators are of other kinds than the worker's, which matches objects
//! to the frame with its own (Immerkaer's noise, Crete-Roffet's blur): a check of the editor
//! must not be decided by the editor's own measure.

use image::{GrayImage, RgbImage};

/// Inside: mask pixels at least this far (chessboard distance) from any pixel outside it, so
/// that the border (the seam measure's business) does not count.
pub const INSET_PX: u32 = 2;
/// The ring: pixels outside the mask this far from it (chessboard distance), both included.
pub const RING_PX: (u32, u32) = (4, 12);
/// Below these the ring gives no reference: the ratio is not taken.
const MIN_NOISE: f64 = 0.3;
const MIN_GRADIENT: f64 = 0.5;
const MIN_PIXELS: usize = 64;

/// Inside over ring: about 1 when the edit has the noise and sharpness of its surroundings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detectability {
    /// Noise (the mean absolute diagonal Haar coefficient, scaled to a Gaussian's standard
    /// deviation: Donoho's wavelet estimate with the mean for the median, which quantised
    /// smooth images would make 0).
    pub noise_ratio: Option<f64>,
    /// Sharpness (mean absolute 4-neighbour Laplacian over mean absolute central gradient).
    pub sharpness_ratio: Option<f64>,
}

/// The measures of an edit (`mask` > 127 inside) on `edited`; None for an empty mask.
pub fn measure(edited: &RgbImage, mask: &GrayImage) -> Option<Detectability> {
    let (w, h) = edited.dimensions();
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for (x, y, p) in mask.enumerate_pixels() {
        if p.0[0] > 127 {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
    }
    if x1 == 0 {
        return None;
    }
    let pad = RING_PX.1 + 2;
    let (rx0, ry0) = (x0.saturating_sub(pad), y0.saturating_sub(pad));
    let (rx1, ry1) = ((x1 + pad).min(w), (y1 + pad).min(h));
    let (rw, rh) = ((rx1 - rx0) as usize, (ry1 - ry0) as usize);
    let mut grey = vec![0i32; rw * rh];
    let mut inside = vec![false; rw * rh];
    for y in 0..rh {
        for x in 0..rw {
            let p = edited.get_pixel(rx0 + x as u32, ry0 + y as u32).0;
            // ITU-R BT.601 luma, rounded.
            grey[y * rw + x] = (299 * p[0] as i32 + 587 * p[1] as i32 + 114 * p[2] as i32 + 500) / 1000;
            inside[y * rw + x] = mask.get_pixel(rx0 + x as u32, ry0 + y as u32).0[0] > 127;
        }
    }
    // The region's border counts as outside the mask (the mask may touch the frame's edge).
    let to_outside = chessboard_distance(&inside, rw, rh, false);
    let to_inside = chessboard_distance(&inside.iter().map(|m| !m).collect::<Vec<_>>(), rw, rh, true);
    let core: Vec<bool> = (0..rw * rh).map(|i| inside[i] && to_outside[i] > INSET_PX).collect();
    let ring: Vec<bool> = (0..rw * rh).map(|i| !inside[i] && (RING_PX.0..=RING_PX.1).contains(&to_inside[i])).collect();
    let ratio = |a: Option<f64>, b: Option<f64>, floor: f64| match (a, b) {
        (Some(a), Some(b)) if b >= floor => Some(a / b),
        _ => None,
    };
    Some(Detectability {
        noise_ratio: ratio(noise(&grey, &core, rw, rh), noise(&grey, &ring, rw, rh), MIN_NOISE),
        sharpness_ratio: match (sharpness(&grey, &core, rw, rh), sharpness(&grey, &ring, rw, rh)) {
            (Some((lap_in, grad_in)), Some((lap_ring, grad_ring))) if grad_in >= MIN_GRADIENT && grad_ring >= MIN_GRADIENT => {
                Some((lap_in / grad_in) / (lap_ring / grad_ring))
            }
            _ => None,
        },
    })
}

/// Per pixel, the chessboard distance to the nearest pixel where `set` is false (0 there);
/// beyond the region's border counts as false unless `border_inside`.
fn chessboard_distance(set: &[bool], w: usize, h: usize, border_inside: bool) -> Vec<u32> {
    let far = (w + h) as u32;
    let mut d: Vec<u32> = set.iter().map(|&s| if s { far } else { 0 }).collect();
    let edge = if border_inside { far } else { 0 };
    let at = |d: &Vec<u32>, x: isize, y: isize| if x < 0 || y < 0 || x >= w as isize || y >= h as isize { edge } else { d[y as usize * w + x as usize] };
    for y in 0..h as isize {
        for x in 0..w as isize {
            let i = y as usize * w + x as usize;
            if d[i] > 0 {
                let m = [at(&d, x - 1, y), at(&d, x - 1, y - 1), at(&d, x, y - 1), at(&d, x + 1, y - 1)].into_iter().min().unwrap_or(0);
                d[i] = d[i].min(m.saturating_add(1));
            }
        }
    }
    for y in (0..h as isize).rev() {
        for x in (0..w as isize).rev() {
            let i = y as usize * w + x as usize;
            if d[i] > 0 {
                let m = [at(&d, x + 1, y), at(&d, x + 1, y + 1), at(&d, x, y + 1), at(&d, x - 1, y + 1)].into_iter().min().unwrap_or(0);
                d[i] = d[i].min(m.saturating_add(1));
            }
        }
    }
    d
}

/// The wavelet noise estimate over the 2x2 blocks (on the region's even grid) wholly in `set`.
fn noise(grey: &[i32], set: &[bool], w: usize, h: usize) -> Option<f64> {
    let (mut sum, mut n) = (0i64, 0usize);
    for y in (0..h.saturating_sub(1)).step_by(2) {
        for x in (0..w.saturating_sub(1)).step_by(2) {
            let (a, b, c, d) = (y * w + x, y * w + x + 1, (y + 1) * w + x, (y + 1) * w + x + 1);
            if set[a] && set[b] && set[c] && set[d] {
                // Twice the diagonal coefficient (a - b - c + d) / 2, kept an integer.
                sum += (grey[a] - grey[b] - grey[c] + grey[d]).abs() as i64;
                n += 1;
            }
        }
    }
    // E|N(0, s)| = s * sqrt(2 / pi).
    (n >= MIN_PIXELS / 4).then(|| sum as f64 / 2.0 / n as f64 * (std::f64::consts::PI / 2.0).sqrt())
}

/// (mean |Laplacian|, mean |gradient|) over the pixels of `set` away from the region's edge.
fn sharpness(grey: &[i32], set: &[bool], w: usize, h: usize) -> Option<(f64, f64)> {
    let (mut lap, mut grad, mut n) = (0i64, 0i64, 0usize);
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            if !set[i] {
                continue;
            }
            let (l, r, u, d) = (grey[i - 1], grey[i + 1], grey[i - w], grey[i + w]);
            lap += (l + r + u + d - 4 * grey[i]).abs() as i64;
            grad += ((r - l).abs() + (d - u).abs()) as i64;
            n += 1;
        }
    }
    (n >= MIN_PIXELS).then(|| (lap as f64 / n as f64, grad as f64 / 2.0 / n as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic noise field: a small linear congruential generator, no crate.
    fn noisy(w: u32, h: u32, sigma_in: f64, sigma_out: f64, inside: impl Fn(u32, u32) -> bool) -> RgbImage {
        let mut state = 12345u64;
        let mut gauss = move || {
            let mut s = 0.0;
            for _ in 0..12 {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        };
        RgbImage::from_fn(w, h, |x, y| {
            let v = (128.0 + gauss() * if inside(x, y) { sigma_in } else { sigma_out }).round().clamp(0.0, 255.0) as u8;
            image::Rgb([v, v, v])
        })
    }

    #[test]
    fn matching_noise_reads_one_and_a_flat_patch_reads_low() {
        let square = |x: u32, y: u32| (40..80).contains(&x) && (40..80).contains(&y);
        let mask = GrayImage::from_fn(120, 120, |x, y| image::Luma([if square(x, y) { 255 } else { 0 }]));
        let same = measure(&noisy(120, 120, 6.0, 6.0, square), &mask).unwrap();
        let r = same.noise_ratio.unwrap();
        assert!((0.8..1.25).contains(&r), "{same:?}");
        let s = same.sharpness_ratio.unwrap();
        assert!((0.8..1.25).contains(&s), "{same:?}");
        let flat = measure(&noisy(120, 120, 1.0, 6.0, square), &mask).unwrap();
        assert!(flat.noise_ratio.unwrap() < 0.35, "{flat:?}");
        assert!(measure(&noisy(10, 10, 1.0, 1.0, |_, _| false), &GrayImage::new(10, 10)).is_none());
    }

    #[test]
    fn distances_are_chessboard() {
        let set: Vec<bool> = (0..25).map(|i| i != 12).collect();
        let d = chessboard_distance(&set, 5, 5, true);
        assert_eq!(d[12], 0);
        assert_eq!(d[0], 2);
        assert_eq!(d[6], 1);
        let d = chessboard_distance(&[true; 25], 5, 5, false);
        assert_eq!((d[0], d[12]), (1, 3));
    }
}
