//! Voters and their layout: each voter p with distance D gets the squared bounds of its inlier
//! test, (D − θ)² < ‖h − p‖² < (D + θ)² (the lower one dropped when D < θ), in f64 columns for
//! the exact tests and, moved by a margin that covers every f32 rounding, in the f32 kernel's
//! layout (see `score.rs` for how the two are used).
//!
//! Invariant of [`Voters`] (the exact passes' SIMD loads rely on it, `winner.rs`): the five f64
//! columns have the same length, a multiple of [`EXACT_BLOCK`], padded with voters that never
//! count. Only [`Voters::new`] makes one, and the fields are private.

use crate::alloc::{try_vec, AllocError};
use crate::error::VoteError;
use crate::kernel::{KernelVoters, LANES};
use crate::Point;

/// f64 voters are padded to a multiple of this (the exact passes run 8 lanes × 8).
pub const EXACT_BLOCK: usize = 64;

/// Unit roundoff of f32.
const F32_EPS: f64 = 1.0 / (1u64 << 24) as f64;

/// Voters laid out for the inlier tests (structure of arrays, so the loops vectorise).
#[derive(Debug, Clone)]
pub struct Voters {
    n: usize,
    threshold: f64,
    /// Integer origin near the voters: the f32 kernel works in coordinates relative to it, where
    /// pixel voters stay exact.
    origin: Point,
    /// A hypothesis farther than this from the origin (max norm) is supported by no voter.
    far: f64,
    /// f64 arrays padded to [`EXACT_BLOCK`] with voters that never count.
    x: Vec<f64>,
    y: Vec<f64>,
    r: Vec<f64>,
    lo2: Vec<f64>,
    hi2: Vec<f64>,
    /// Per voter, a bound on the f32 kernel's error in d² (None when f32 cannot be trusted).
    margin: Option<Vec<f64>>,
    loose: KernelVoters,
}

impl Voters {
    /// Voters at `points` with distances `radii` (one per point) and inlier threshold θ.
    ///
    /// # Errors
    /// [`VoteError::OutOfMemory`] naming `n_voters` when the columns cannot be allocated (they
    /// are a few times the voters' size, which the caller's field already holds).
    ///
    /// # Panics
    /// When `radii` and `points` differ in length (the checked entry points return an error
    /// first).
    pub fn new(points: &[Point], radii: &[f64], threshold: f64) -> Result<Self, VoteError> {
        assert_eq!(points.len(), radii.len(), "one radius per voter");
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: `new_avx512` needs only AVX-512F, which the CPU has (checked just above).
                return unsafe { Self::new_avx512(points, radii, threshold) };
            }
        }
        Self::build(points, radii, threshold)
    }

    /// [`Voters::build`] compiled for AVX-512: its passes are simple maps and folds over the
    /// voters, which get 8 or 16 lanes here instead of baseline x86-64's 2 or 4 (the crate
    /// builds for any x86-64; this was 13 % of a preemptive vote).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn new_avx512(points: &[Point], radii: &[f64], threshold: f64) -> Result<Self, VoteError> {
        Self::build(points, radii, threshold)
    }

    #[inline(always)]
    fn build(points: &[Point], radii: &[f64], threshold: f64) -> Result<Self, VoteError> {
        let n = points.len();
        // One pass per array (each a plain map, which vectorises), padded to whole blocks with
        // voters that never count.
        let padded = n.next_multiple_of(EXACT_BLOCK);
        let x = padded_column(points.iter().map(|p| p[0]), padded, 0.0)?;
        let y = padded_column(points.iter().map(|p| p[1]), padded, 0.0)?;
        let r = padded_column(radii.iter().copied(), padded, 0.0)?;
        let lo2 = padded_column(
            radii.iter().map(|&r| {
                if r > threshold {
                    (r - threshold) * (r - threshold)
                } else {
                    -1.0
                }
            }),
            padded,
            f64::INFINITY,
        )?;
        let hi2 = padded_column(
            radii.iter().map(|&r| (r + threshold) * (r + threshold)),
            padded,
            f64::NEG_INFINITY,
        )?;
        let (origin, far, margin) = kernel_frame(&x[..n], &y[..n], &r[..n], threshold);
        let mut v = Voters {
            n,
            threshold,
            origin,
            far,
            x,
            y,
            r,
            lo2,
            hi2,
            margin,
            loose: KernelVoters::default(),
        };
        v.loose = v.kernel_voters(1.0)?;
        Ok(v)
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The columns x, y, D, lower and upper squared bound, each padded to the same multiple of
    /// [`EXACT_BLOCK`]; voter i is entry i of each (i < [`Voters::len`]).
    #[inline]
    pub fn columns(&self) -> [&[f64]; 5] {
        [&self.x, &self.y, &self.r, &self.lo2, &self.hi2]
    }

    /// Coordinates (x, y) and distance D of voter i.
    #[inline]
    pub fn voter(&self, i: usize) -> (f64, f64, f64) {
        (self.x[i], self.y[i], self.r[i])
    }

    /// The f32 layout with bounds moved outwards (`sign` = 1: loose) or inwards (-1: tight); an
    /// empty one when the voters are scored in f64 only; an error when its columns cannot be
    /// allocated.
    #[inline(always)]
    pub(crate) fn kernel_voters(&self, sign: f64) -> Result<KernelVoters, VoteError> {
        let Some(margin) = &self.margin else {
            return Ok(KernelVoters::default());
        };
        let n = self.n;
        let (ox, oy) = (self.origin[0], self.origin[1]);
        // Room for the kernel's padding up front, so that padding moves nothing.
        let room = n.next_multiple_of(LANES);
        KernelVoters::new(
            f32_column(self.x[..n].iter().map(|&x| (x - ox) as f32), room)?,
            f32_column(self.y[..n].iter().map(|&y| (y - oy) as f32), room)?,
            // A dropped lower bound (-1) stays dropped: d² >= 0 always passes it.
            f32_column(
                self.lo2[..n].iter().zip(margin).map(|(&lo, &m)| {
                    if lo < 0.0 {
                        -1.0
                    } else {
                        (lo - sign * m) as f32
                    }
                }),
                room,
            )?,
            f32_column(
                self.hi2[..n]
                    .iter()
                    .zip(margin)
                    .map(|(&hi, &m)| (hi + sign * m) as f32),
                room,
            )?,
        )
    }

    /// The loose f32 layout (bounds widened by the margin); None when the voters are scored in
    /// f64 only.
    #[inline]
    pub fn loose_layout(&self) -> Option<&KernelVoters> {
        self.margin.as_ref().map(|_| &self.loose)
    }

    /// The tight f32 layout (bounds narrowed by the margin) for `Voters::range_scores`; None
    /// when the voters are scored in f64 only; an error when it cannot be allocated.
    pub fn tight_layout(&self) -> Result<Option<KernelVoters>, VoteError> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: `tight_layout_avx512` needs only AVX-512F, which the CPU has (checked
                // just above).
                return unsafe { self.tight_layout_avx512() };
            }
        }
        self.margin
            .as_ref()
            .map(|_| self.kernel_voters(-1.0))
            .transpose()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn tight_layout_avx512(&self) -> Result<Option<KernelVoters>, VoteError> {
        self.margin
            .as_ref()
            .map(|_| self.kernel_voters(-1.0))
            .transpose()
    }

    /// Whether voter i supports h (the definition, in f64).
    #[inline]
    pub fn is_inlier(&self, i: usize, h: Point) -> bool {
        let dx = h[0] - self.x[i];
        let dy = h[1] - self.y[i];
        let d2 = dx * dx + dy * dy;
        d2 > self.lo2[i] && d2 < self.hi2[i]
    }

    /// Relative f32 coordinates of h for the kernel; NaN (no support) when h is beyond `far`.
    #[inline]
    pub(crate) fn relative(&self, h: Point) -> [f32; 2] {
        let (dx, dy) = (h[0] - self.origin[0], h[1] - self.origin[1]);
        if dx.abs() <= self.far && dy.abs() <= self.far {
            [dx as f32, dy as f32]
        } else {
            [f32::NAN; 2]
        }
    }
}

/// `values` collected into a Vec with room for `room` values (at least as many as `values`).
#[inline(always)]
fn f32_column(values: impl Iterator<Item = f32>, room: usize) -> Result<Vec<f32>, AllocError> {
    let mut v = try_vec(room, "n_voters")?;
    v.extend(values);
    Ok(v)
}

/// `values` collected into a Vec of length `len` (at least as many as `values`), filled up
/// with `pad`.
#[inline(always)]
fn padded_column(
    values: impl Iterator<Item = f64>,
    len: usize,
    pad: f64,
) -> Result<Vec<f64>, AllocError> {
    let mut v = try_vec(len, "n_voters")?;
    v.extend(values);
    v.resize(len, pad);
    Ok(v)
}
/// The f32 kernel's frame: an integer origin (the middle of the voters' bounding box), the
/// distance beyond which no voter supports a hypothesis, and per voter a bound on the error of
/// the kernel's d² near that voter's bounds.
///
/// With u = 2⁻²⁴, |h'|, |p'| <= A (max norm, relative coordinates) and d <= b = D + θ near a
/// bound, rounding h', p', h' − p', the squares and their sum moves d² by at most
/// u (2.9 A b + 4.1 b²), and rounding the bound itself by u b². The margin doubles that.
/// Inputs too large for f32 (A >= 1e18) get no margin: they are scored in f64 only.
#[inline(always)]
fn kernel_frame(x: &[f64], y: &[f64], r: &[f64], threshold: f64) -> (Point, f64, Option<Vec<f64>>) {
    if x.is_empty() {
        return ([0.0; 2], 0.0, None);
    }
    let bbox = |v: &[f64]| {
        v.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &a| {
                (lo.min(a), hi.max(a))
            })
    };
    let ((x0, x1), (y0, y1)) = (bbox(x), bbox(y));
    let origin = [(0.5 * (x0 + x1)).round(), (0.5 * (y0 + y1)).round()];
    let spread = x
        .iter()
        .zip(y)
        .map(|(a, b)| (a - origin[0]).abs().max((b - origin[1]).abs()))
        .fold(0.0, f64::max);
    let d_max = r.iter().copied().fold(0.0, f64::max);
    let far = 2.0 * (spread + d_max + threshold) + 1.0;
    let a = spread + far;
    if !(a.is_finite() && a < 1e18) {
        return (origin, far, None);
    }
    let margin = r
        .iter()
        .map(|&d| {
            let b = d + threshold;
            F32_EPS * (6.0 * a + 12.0 * b) * b
        })
        .collect();
    (origin, far, Some(margin))
}
