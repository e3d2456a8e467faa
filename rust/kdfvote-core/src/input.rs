//! What the votes take and give, and the checks of their inputs: the shape of a batch of fields,
//! the outcome per keypoint, bounds on the parameters, the scan for invalid values and the
//! object pixels of the masks. Both votes (`vote`, `direction`) build on it.

use crate::error::VoteError;
use crate::Point;
use rayon::prelude::*;

/// Shape of a batch of fields (B, K, H, W); the mask is (B, H, W).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldShape {
    pub batch: usize,
    pub keypoints: usize,
    pub height: usize,
    pub width: usize,
}

impl FieldShape {
    pub(crate) fn pixels(&self) -> usize {
        self.height * self.width
    }
}

/// Upper bound on `n_triplets` (and the direction vote's hypotheses): 2^24 triplets already need
/// ~1 GB of hypotheses and counts per keypoint. Within the bound the big buffers are reserved
/// fallibly, so a machine without that memory gets [`VoteError::OutOfMemory`], not an abort.
pub const MAX_TRIPLETS: usize = 1 << 24;

/// The outcome for one keypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeypointVote {
    /// NaN when fewer than 3 voters took part.
    pub keypoint: Point,
    /// Inliers of the winning hypothesis (before refinement).
    pub score: i64,
    /// Voters that took part.
    pub n_voters: i64,
    /// Set when `refine` is on.
    pub covariance: Option<[[f64; 2]; 2]>,
}

/// `threshold` is a finite number > 0.
pub(crate) fn check_threshold(threshold: f64) -> Result<(), VoteError> {
    if threshold.is_finite() && threshold > 0.0 {
        Ok(())
    } else {
        Err(VoteError::Parameter {
            arg: "threshold",
            expected: "a finite number > 0",
            got: threshold.to_string(),
        })
    }
}

/// Index of the first value failing `valid`, scanned in parallel over large chunks (a
/// per-element parallel search is many times slower). Each chunk is first tested with a
/// non-short-circuiting fold, which vectorises; only a failing chunk is searched.
pub(crate) fn first_invalid(values: &[f32], valid: impl Fn(f32) -> bool + Sync) -> Option<usize> {
    const CHUNK: usize = 1 << 16;
    values
        .par_chunks(CHUNK)
        .enumerate()
        .filter_map(|(c, chunk)| {
            if all_valid(chunk, &valid) {
                return None;
            }
            chunk.iter().position(|&v| !valid(v)).map(|i| c * CHUNK + i)
        })
        .min()
}

/// Whether every value passes `valid`: a fold without short-circuit, which vectorises; on
/// AVX-512 with 16 lanes (the crate builds for baseline x86-64, where it got 4, and the scan
/// of the fields was 8 % of a preemptive vote).
fn all_valid(chunk: &[f32], valid: &impl Fn(f32) -> bool) -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: `all_valid_avx512` needs only AVX-512F, which the CPU has (checked just
            // above).
            return unsafe { all_valid_avx512(chunk, valid) };
        }
    }
    all_valid_portable(chunk, valid)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn all_valid_avx512(chunk: &[f32], valid: &impl Fn(f32) -> bool) -> bool {
    all_valid_portable(chunk, valid)
}

#[inline(always)]
fn all_valid_portable(chunk: &[f32], valid: &impl Fn(f32) -> bool) -> bool {
    chunk.iter().fold(true, |ok, &v| ok & valid(v))
}

/// The object pixels (row-major indices, ascending) of each of the batch's masks; an empty mask
/// is an error naming its batch index.
pub(crate) fn object_pixels(mask: &[u8], shape: FieldShape) -> Result<Vec<Vec<u32>>, VoteError> {
    let pixels = object_pixel_lists(mask, shape);
    match pixels.iter().position(|p| p.is_empty()) {
        Some(b) => Err(VoteError::EmptyMask { batch_index: b }),
        None => Ok(pixels),
    }
}

/// The object pixels of each mask, empty ones included. A first pass counts them (a plain sum,
/// which vectorises); the second writes every pixel's index and advances past the object ones
/// only, without a branch (an `if` per pixel mispredicted at every edge of the mask: this
/// serial scan was 5 % of a preemptive vote), skipping eight background pixels at a time.
pub(crate) fn object_pixel_lists(mask: &[u8], shape: FieldShape) -> Vec<Vec<u32>> {
    let hw = shape.pixels();
    (0..shape.batch)
        .into_par_iter()
        .map(|b| {
            let m = &mask[b * hw..(b + 1) * hw];
            let count = m.iter().map(|&v| (v != 0) as usize).sum::<usize>();
            let mut out = vec![0u32; count + 1]; // + 1: the slot written past the last pixel
            let mut n = 0;
            for (w, bytes) in m.chunks(8).enumerate() {
                if bytes.len() == 8 && u64::from_ne_bytes(bytes.try_into().expect("8")) == 0 {
                    continue;
                }
                for (i, &v) in bytes.iter().enumerate() {
                    out[n] = (8 * w + i) as u32;
                    n += (v != 0) as usize;
                }
            }
            out.truncate(n);
            out
        })
        .collect()
}

/// The error for the bad distance at flat index `i` of `kdf`, naming its (b, k, y, x).
pub(crate) fn invalid_distance(kdf: &[f32], shape: FieldShape, i: usize) -> VoteError {
    let hw = shape.pixels();
    let (task, pix) = (i / hw, i % hw);
    VoteError::InvalidDistance {
        arg: "kdf",
        index: vec![
            task / shape.keypoints,
            task % shape.keypoints,
            pix / shape.width,
            pix % shape.width,
        ],
        value: kdf[i] as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Purpose, Stream};

    fn shape(b: usize, k: usize, h: usize, w: usize) -> FieldShape {
        FieldShape {
            batch: b,
            keypoints: k,
            height: h,
            width: w,
        }
    }

    #[test]
    fn object_pixels_match_a_plain_filter() {
        // Odd sizes leave a tail shorter than the 8-byte words.
        for (h, w) in [(1, 1), (3, 5), (7, 13), (16, 16)] {
            let s = Stream::new(7, (h * w) as u64, Purpose::Voters);
            let mask: Vec<u8> = (0..2 * h * w)
                .map(|i| (s.below(i as u64, 3) == 0) as u8 * (1 + (i % 200) as u8))
                .collect();
            let got = object_pixel_lists(&mask, shape(2, 1, h, w));
            for (b, pixels) in got.iter().enumerate() {
                let m = &mask[b * h * w..(b + 1) * h * w];
                let want: Vec<u32> = (0..(h * w) as u32)
                    .filter(|&i| m[i as usize] != 0)
                    .collect();
                assert_eq!(pixels, &want, "{h} x {w}, mask {b}");
            }
        }
    }
}
