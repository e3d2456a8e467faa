//! Inlier counting: every voter checks every hypothesis.
//!
//! A voter p with distance D supports h when | ‖h − p‖ − D | < θ. With d = ‖h − p‖ ≥ 0 that is
//! (D − θ)² < d² < (D + θ)² (the lower bound dropped when D < θ), which needs no square root; the
//! bounds are computed once per voter. That f64 test is the definition; the hot loop runs it in
//! f32 (`kernel.rs`) with each bound moved by a margin larger than any f32 rounding, which gives a
//! *loose* count (never below the exact one) or a *tight* count (never above it). Where the two
//! agree the count is exact; elsewhere the f64 test decides.

use crate::error::VoteError;
use crate::kernel::{self, KernelVoters};
use crate::Point;
use rayon::prelude::*;

/// Hypotheses scored per rayon task: large enough to amortise scheduling, small enough to balance.
const HYPOTHESES_PER_TASK: usize = 64;

/// Voter tests per rayon task of [`Voters::range_scores`]: a full-setting task's worth
/// (64 hypotheses × 4096 voters). A preemptive block is short, so a task holds many more
/// hypotheses; with 64 per task a round split into microsecond tasks, and 2 threads ran
/// the preemptive vote only 1.26× faster than 1.
const TESTS_PER_TASK: usize = HYPOTHESES_PER_TASK * 4096;

/// f64 voters are padded to a multiple of this (the exact passes run 8 lanes × 8).
pub(crate) const EXACT_BLOCK: usize = 64;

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
    pub(crate) x: Vec<f64>,
    pub(crate) y: Vec<f64>,
    pub(crate) r: Vec<f64>,
    pub(crate) lo2: Vec<f64>,
    pub(crate) hi2: Vec<f64>,
    /// Per voter, a bound on the f32 kernel's error in d² (None when f32 cannot be trusted).
    margin: Option<Vec<f64>>,
    loose: KernelVoters,
}

impl Voters {
    pub fn new(points: &[Point], radii: &[f64], threshold: f64) -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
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
    unsafe fn new_avx512(points: &[Point], radii: &[f64], threshold: f64) -> Self {
        Self::build(points, radii, threshold)
    }

    #[inline(always)]
    fn build(points: &[Point], radii: &[f64], threshold: f64) -> Self {
        let n = points.len();
        // One pass per array (each a plain map, which vectorises), padded to whole blocks with
        // voters that never count.
        let padded = n.next_multiple_of(EXACT_BLOCK);
        let x = padded_column(points.iter().map(|p| p[0]), padded, 0.0);
        let y = padded_column(points.iter().map(|p| p[1]), padded, 0.0);
        let r = padded_column(radii.iter().copied(), padded, 0.0);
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
        );
        let hi2 = padded_column(
            radii.iter().map(|&r| (r + threshold) * (r + threshold)),
            padded,
            f64::NEG_INFINITY,
        );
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
        v.loose = v.kernel_voters(1.0);
        v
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

    /// The f32 layout with bounds moved outwards (`sign` = 1: loose) or inwards (-1: tight).
    #[inline(always)]
    fn kernel_voters(&self, sign: f64) -> KernelVoters {
        let Some(margin) = &self.margin else {
            return KernelVoters::default();
        };
        let n = self.n;
        let (ox, oy) = (self.origin[0], self.origin[1]);
        let mut k = KernelVoters {
            x: self.x[..n].iter().map(|&x| (x - ox) as f32).collect(),
            y: self.y[..n].iter().map(|&y| (y - oy) as f32).collect(),
            // A dropped lower bound (-1) stays dropped: d² >= 0 always passes it.
            lo2: self.lo2[..n]
                .iter()
                .zip(margin)
                .map(|(&lo, &m)| {
                    if lo < 0.0 {
                        -1.0
                    } else {
                        (lo - sign * m) as f32
                    }
                })
                .collect(),
            hi2: self.hi2[..n]
                .iter()
                .zip(margin)
                .map(|(&hi, &m)| (hi + sign * m) as f32)
                .collect(),
        };
        k.pad();
        k
    }

    /// Whether voter i supports h (the definition, in f64).
    #[inline]
    pub fn is_inlier(&self, i: usize, h: Point) -> bool {
        let dx = h[0] - self.x[i];
        let dy = h[1] - self.y[i];
        let d2 = dx * dx + dy * dy;
        d2 > self.lo2[i] && d2 < self.hi2[i]
    }

    /// Exact number of voters supporting h (0 for a NaN hypothesis).
    pub fn count_inliers(&self, h: Point) -> i64 {
        self.count_range(h, 0, self.n)
    }

    /// Exact number of voters i in [start, end) supporting h.
    pub fn count_range(&self, h: Point, start: usize, end: usize) -> i64 {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { count_range_avx512(self, h, start, end) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { count_range_avx2(self, h, start, end) };
            }
        }
        count_range_portable(self, h, start, end)
    }

    /// Σ (‖h − p‖ − D_p)² over the inliers of h: how well its supporters fit it.
    pub fn inlier_sq_residuals(&self, h: Point) -> f64 {
        crate::winner::evaluate(self, h, u32::MAX, None).map_or(0.0, |e| e.1)
    }

    /// Relative f32 coordinates of h for the kernel; NaN (no support) when h is beyond `far`.
    #[inline]
    fn relative(&self, h: Point) -> [f32; 2] {
        let (dx, dy) = (h[0] - self.origin[0], h[1] - self.origin[1]);
        if dx.abs() <= self.far && dy.abs() <= self.far {
            [dx as f32, dy as f32]
        } else {
            [f32::NAN; 2]
        }
    }

    fn kernel_counts(&self, k: &KernelVoters, hyps: &[Point], out: &mut [u32]) {
        let rel: Vec<[f32; 2]> = hyps.iter().map(|&h| self.relative(h)).collect();
        kernel::count(k, &rel, out);
    }

    /// Counts never below the exact ones, in parallel on the current rayon pool: the vote's
    /// first pass. Equal to the exact counts but for voters within the f32 margin of a bound.
    pub fn loose_counts(&self, hyps: &[Point], out: &mut [u32]) {
        if self.margin.is_none() {
            out.par_iter_mut()
                .zip(hyps.par_iter())
                .for_each(|(o, &h)| *o = self.count_inliers(h) as u32);
            return;
        }
        out.par_chunks_mut(HYPOTHESES_PER_TASK)
            .zip(hyps.par_chunks(HYPOTHESES_PER_TASK))
            .for_each(|(o, h)| self.kernel_counts(&self.loose, h, o));
    }

    /// The tight f32 layout (bounds narrowed by the margin) for [`Voters::range_scores`]; None
    /// when the voters are scored in f64 only.
    pub fn tight_layout(&self) -> Option<KernelVoters> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { self.tight_layout_avx512() };
            }
        }
        self.margin.as_ref().map(|_| self.kernel_voters(-1.0))
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn tight_layout_avx512(&self) -> Option<KernelVoters> {
        self.margin.as_ref().map(|_| self.kernel_voters(-1.0))
    }

    /// Counts of a few hypotheses on every voter for [`crate::winner::select_winner`]: exact
    /// for each one that can reach the best count, an upper bound below it for the rest. The
    /// f32 kernel gives loose and tight counts in one pass; the best tight count is a floor
    /// under the winner's, and only a hypothesis whose loose count reaches it while the two
    /// disagree is counted in f64. With exact counts `select_winner` fits only the hypotheses
    /// tied at the top (with loose ones it fitted every one near the top).
    pub fn contender_counts(&self, tight: Option<&KernelVoters>, hyps: &[Point]) -> Vec<u32> {
        let n = self.n;
        let Some(tight) = tight.filter(|_| self.margin.is_some()) else {
            return hyps
                .iter()
                .map(|&h| self.count_range(h, 0, n) as u32)
                .collect();
        };
        let rel: Vec<[f32; 2]> = hyps.iter().map(|&h| self.relative(h)).collect();
        let (mut hi, mut lo) = (vec![0u32; hyps.len()], vec![0u32; hyps.len()]);
        kernel::count_range_pair(&self.loose, tight, 0..n, &rel, &mut hi, &mut lo);
        let floor = lo.iter().copied().max().unwrap_or(0);
        for (j, &h) in hyps.iter().enumerate() {
            if hi[j] >= floor && hi[j] != lo[j] {
                hi[j] = self.count_range(h, 0, n) as u32;
            }
        }
        hi
    }

    /// Exact counts of `hyps` on the voters in `range` (a block: it starts at a multiple of
    /// [`kernel::LANES`] and ends at one or at the last voter), in parallel on the current pool:
    /// the f32 kernel with loose and `tight` bounds, the f64 test where they disagree.
    pub fn range_scores(
        &self,
        tight: Option<&KernelVoters>,
        range: std::ops::Range<usize>,
        hyps: &[Point],
        out: &mut [i64],
    ) {
        assert_eq!(hyps.len(), out.len());
        let Some(tight) = tight.filter(|_| self.margin.is_some()) else {
            out.par_iter_mut()
                .zip(hyps.par_iter())
                .for_each(|(o, &h)| *o = self.count_range(h, range.start, range.end));
            return;
        };
        let per_task = (TESTS_PER_TASK / range.len().max(1)).max(HYPOTHESES_PER_TASK);
        out.par_chunks_mut(per_task)
            .zip(hyps.par_chunks(per_task))
            .for_each(|(o, h)| {
                let rel: Vec<[f32; 2]> = h.iter().map(|&h| self.relative(h)).collect();
                let mut lo = vec![0u32; h.len()];
                let mut hi = vec![0u32; h.len()];
                kernel::count_range_pair(&self.loose, tight, range.clone(), &rel, &mut hi, &mut lo);
                for j in 0..h.len() {
                    o[j] = if lo[j] == hi[j] {
                        lo[j] as i64
                    } else {
                        self.count_range(h[j], range.start, range.end)
                    };
                }
            });
    }

    /// Exact scores of many hypotheses, in parallel on the current rayon pool: the f32 kernel with
    /// loose and tight bounds, and the f64 test for the hypotheses where they disagree.
    pub fn scores(&self, hyps: &[Point]) -> Vec<i64> {
        let mut out = vec![0i64; hyps.len()];
        if self.margin.is_none() {
            out.par_iter_mut()
                .zip(hyps.par_iter())
                .for_each(|(o, &h)| *o = self.count_inliers(h));
            return out;
        }
        let tight = self.kernel_voters(-1.0);
        out.par_chunks_mut(HYPOTHESES_PER_TASK)
            .zip(hyps.par_chunks(HYPOTHESES_PER_TASK))
            .for_each(|(o, h)| {
                let mut lo = vec![0u32; h.len()];
                let mut hi = vec![0u32; h.len()];
                self.kernel_counts(&tight, h, &mut lo);
                self.kernel_counts(&self.loose, h, &mut hi);
                for j in 0..h.len() {
                    o[j] = if lo[j] == hi[j] {
                        lo[j] as i64
                    } else {
                        self.count_inliers(h[j])
                    };
                }
            });
        out
    }
}

/// `values` collected into a Vec of length `len`, filled up with `pad`.
#[inline(always)]
fn padded_column(values: impl Iterator<Item = f64>, len: usize, pad: f64) -> Vec<f64> {
    let mut v = Vec::with_capacity(len);
    v.extend(values);
    v.resize(len, pad);
    v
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

#[inline(always)]
fn count_range_portable(v: &Voters, h: Point, start: usize, end: usize) -> i64 {
    let (hx, hy) = (h[0], h[1]);
    // Zipped slices, not indices: no bounds checks, so the loop vectorises.
    let (x, y) = (&v.x[start..end], &v.y[start..end]);
    let (lo2, hi2) = (&v.lo2[start..end], &v.hi2[start..end]);
    let mut n = 0i64;
    for (((&x, &y), &lo2), &hi2) in x.iter().zip(y).zip(lo2).zip(hi2) {
        let dx = hx - x;
        let dy = hy - y;
        let d2 = dx * dx + dy * dy;
        n += ((d2 > lo2) & (d2 < hi2)) as i64;
    }
    n
}

/// The same loop compiled for AVX2; chosen at run time so the wheel still runs on older CPUs.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn count_range_avx2(v: &Voters, h: Point, start: usize, end: usize) -> i64 {
    count_range_portable(v, h, start, end)
}

/// Eight f64 lanes where the CPU has them; same arithmetic, so the same counts.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn count_range_avx512(v: &Voters, h: Point, start: usize, end: usize) -> i64 {
    count_range_portable(v, h, start, end)
}

/// Scores of `hyps` against voters (points, radii): the checked entry point for bindings.
pub fn score(
    hyps: &[Point],
    points: &[Point],
    radii: &[f64],
    threshold: f64,
) -> Result<Vec<i64>, VoteError> {
    check_threshold(threshold)?;
    if radii.len() != points.len() {
        return Err(VoteError::Shape {
            arg: "radii",
            expected: format!("({},) to match points", points.len()),
            got: format!("({},)", radii.len()),
        });
    }
    Ok(Voters::new(points, radii, threshold).scores(hyps))
}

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{Purpose, Stream};

    fn naive(h: Point, points: &[Point], radii: &[f64], threshold: f64) -> i64 {
        points
            .iter()
            .zip(radii)
            .filter(|(p, &r)| {
                let d = ((h[0] - p[0]).powi(2) + (h[1] - p[1]).powi(2)).sqrt();
                (d - r).abs() < threshold
            })
            .count() as i64
    }

    /// Uniform in [lo, hi) from draw c of s.
    fn uniform(s: &Stream, c: u64, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (s.draw(c) >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn squared_test_matches_the_definition() {
        let points: Vec<Point> = (0..200)
            .map(|i| [(i % 17) as f64 * 1.3, (i / 17) as f64 * 0.7])
            .collect();
        let radii: Vec<f64> = (0..200).map(|i| (i % 23) as f64 * 0.31).collect();
        let hyps = [[3.0, 2.0], [0.0, 0.0], [100.0, -50.0], [5.5, 5.5]];
        for t in [0.1, 0.4, 2.0, 10.0] {
            let got = score(&hyps, &points, &radii, t).unwrap();
            for (h, g) in hyps.iter().zip(got) {
                assert_eq!(g, naive(*h, &points, &radii, t));
            }
        }
    }

    #[test]
    fn loose_and_tight_bracket_the_exact_counts() {
        // Circles through a keypoint with sub-pixel noise, many voters near the bounds: the f32
        // counts must bracket the f64 ones for every hypothesis, and scores() must be exact.
        let s = Stream::new(1, 2, Purpose::Voters);
        for (scale, far) in [(1.0, 0.0), (40.0, 3000.0)] {
            let k = [30.0 + far, -12.0 - far];
            let points: Vec<Point> = (0..500)
                .map(|i| {
                    [
                        (uniform(&s, 2 * i, 0.0, 256.0) * scale).round(),
                        (uniform(&s, 2 * i + 1, 0.0, 256.0) * scale).round(),
                    ]
                })
                .collect();
            let radii: Vec<f64> = points
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let d = ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt();
                    (d + uniform(&s, 5000 + i as u64, -0.6, 0.6)).abs()
                })
                .collect();
            let hyps: Vec<Point> = (0..300)
                .map(|j| {
                    [
                        k[0] + uniform(&s, 9000 + 2 * j, -1.0, 1.0),
                        k[1] + uniform(&s, 9001 + 2 * j, -1.0, 1.0),
                    ]
                })
                .chain([[f64::NAN, 0.0], [1e9, 1e9], [f64::INFINITY, 0.0]])
                .collect();
            let v = Voters::new(&points, &radii, 0.4);
            let mut loose = vec![0u32; hyps.len()];
            v.loose_counts(&hyps, &mut loose);
            let exact: Vec<i64> = hyps.iter().map(|&h| v.count_inliers(h)).collect();
            let naive_counts: Vec<i64> = hyps
                .iter()
                .map(|&h| naive(h, &points, &radii, 0.4))
                .collect();
            assert!(exact.iter().zip(&loose).all(|(&e, &l)| l as i64 >= e));
            assert_eq!(v.scores(&hyps), exact);
            assert!(exact.iter().any(|&c| c > 100));
            // The squared test is the definition up to f64 rounding at the threshold.
            let off = exact
                .iter()
                .zip(&naive_counts)
                .filter(|(a, b)| a != b)
                .count();
            assert!(off <= 1, "{off}");
        }
    }

    #[test]
    fn every_isa_keeps_loose_counts_above_the_exact_ones() {
        // Voters exactly on the threshold band's edges, hypotheses around them: the widened
        // bounds must hold on AVX-512, AVX2 and the portable path alike.
        let s = Stream::new(3, 4, Purpose::Voters);
        let points: Vec<Point> = (0..333)
            .map(|i| [(i % 37) as f64, (i / 37) as f64])
            .collect();
        let hyps: Vec<Point> = (0..97)
            .map(|j| {
                [
                    uniform(&s, 2 * j, -50.0, 90.0),
                    uniform(&s, 2 * j + 1, -50.0, 60.0),
                ]
            })
            .collect();
        let h0 = hyps[0];
        let radii: Vec<f64> = points
            .iter()
            .map(|p| (((p[0] - h0[0]).powi(2) + (p[1] - h0[1]).powi(2)).sqrt() - 0.4).abs())
            .collect();
        let v = Voters::new(&points, &radii, 0.4);
        let rel: Vec<[f32; 2]> = hyps.iter().map(|&h| v.relative(h)).collect();
        let exact: Vec<i64> = hyps.iter().map(|&h| v.count_inliers(h)).collect();
        for isa in [
            kernel::Isa::Avx512,
            kernel::Isa::Avx2,
            kernel::Isa::Portable,
        ] {
            let mut loose = vec![0u32; hyps.len()];
            kernel::count_on(isa, &v.loose, &rel, &mut loose);
            for (l, e) in loose.iter().zip(&exact) {
                assert!(*l as i64 >= *e, "{isa:?}: {l} < {e}");
            }
        }
    }

    #[test]
    fn huge_coordinates_fall_back_to_f64() {
        let points = [[1e30, 0.0], [0.0, 0.0], [3.0, 4.0]];
        let radii = [1.0, 5.0, 0.0];
        let hyps = [[3.0, 4.0], [0.0, 5.0], [1e30, 1.0]];
        let got = score(&hyps, &points, &radii, 0.5).unwrap();
        let want: Vec<i64> = hyps
            .iter()
            .map(|&h| naive(h, &points, &radii, 0.5))
            .collect();
        assert_eq!(got, want);
    }

    #[test]
    fn voter_at_the_hypothesis_with_small_radius_counts() {
        // d = 0 and D < θ: |0 − D| < θ holds, so the voter supports h.
        assert_eq!(
            score(&[[1.0, 1.0]], &[[1.0, 1.0]], &[0.1], 0.4).unwrap(),
            vec![1]
        );
    }

    #[test]
    fn nan_hypothesis_scores_zero() {
        let s = score(&[[f64::NAN, f64::NAN]], &[[0.0, 0.0]], &[1.0], 0.4).unwrap();
        assert_eq!(s, vec![0]);
    }

    #[test]
    fn empty_voters_score_zero() {
        assert_eq!(score(&[[0.0, 0.0]], &[], &[], 0.4).unwrap(), vec![0]);
    }

    #[test]
    fn bad_threshold_is_an_error() {
        for t in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(score(&[], &[], &[], t).is_err());
        }
    }
}
