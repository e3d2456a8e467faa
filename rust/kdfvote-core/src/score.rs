//! Inlier counting: every voter checks every hypothesis.
//!
//! A voter p with distance D supports h when | ‖h − p‖ − D | < θ. With d = ‖h − p‖ ≥ 0 that is
//! (D − θ)² < d² < (D + θ)² (the lower bound dropped when D < θ), which needs no square root; the
//! bounds are computed once per voter. That f64 test is the definition; the hot loop runs it in
//! f32 (`kernel.rs`) with each bound moved by a margin larger than any f32 rounding, which gives a
//! *loose* count (never below the exact one) or a *tight* count (never above it). Where the two
//! agree the count is exact; elsewhere the f64 test decides. The voters and both layouts are
//! built in `voters.rs`; the counts here.

use crate::alloc::try_zeroed;
use crate::error::VoteError;
use crate::input::check_threshold;
use crate::kernel::{self, KernelVoters};
use crate::voters::Voters;
use crate::Point;
use rayon::prelude::*;

/// Hypotheses scored per rayon task: large enough to amortise scheduling, small enough to balance.
const HYPOTHESES_PER_TASK: usize = 64;

/// Voter tests per rayon task of [`Voters::range_scores`]: a full-setting task's worth
/// (64 hypotheses × 4096 voters). A preemptive block is short, so a task holds many more
/// hypotheses; with 64 per task a round split into microsecond tasks, and 2 threads ran
/// the preemptive vote only 1.26× faster than 1.
const TESTS_PER_TASK: usize = HYPOTHESES_PER_TASK * 4096;

impl Voters {
    /// Exact number of voters supporting h (0 for a NaN hypothesis).
    pub fn count_inliers(&self, h: Point) -> i64 {
        self.count_range(h, 0, self.len())
    }

    /// Exact number of voters i in [start, end) supporting h.
    pub fn count_range(&self, h: Point, start: usize, end: usize) -> i64 {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: `count_range_avx512` needs only AVX-512F, which the CPU has (checked
                // just above).
                return unsafe { count_range_avx512(self, h, start, end) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: `count_range_avx2` needs only AVX2, which the CPU has (checked just
                // above).
                return unsafe { count_range_avx2(self, h, start, end) };
            }
        }
        count_range_portable(self, h, start, end)
    }

    fn kernel_counts(&self, k: &KernelVoters, hyps: &[Point], out: &mut [u32]) {
        let rel: Vec<[f32; 2]> = hyps.iter().map(|&h| self.relative(h)).collect();
        kernel::count(k, &rel, out);
    }

    /// Counts never below the exact ones, in parallel on the current rayon pool: the vote's
    /// first pass. Equal to the exact counts but for voters within the f32 margin of a bound.
    pub fn loose_counts(&self, hyps: &[Point], out: &mut [u32]) {
        let Some(loose) = self.loose_layout() else {
            out.par_iter_mut()
                .zip(hyps.par_iter())
                .for_each(|(o, &h)| *o = self.count_inliers(h) as u32);
            return;
        };
        out.par_chunks_mut(HYPOTHESES_PER_TASK)
            .zip(hyps.par_chunks(HYPOTHESES_PER_TASK))
            .for_each(|(o, h)| self.kernel_counts(loose, h, o));
    }

    /// Counts of a few hypotheses on every voter for `winner::select_winner`: exact
    /// for each one that can reach the best count, an upper bound below it for the rest. The
    /// f32 kernel gives loose and tight counts in one pass; the best tight count is a floor
    /// under the winner's, and only a hypothesis whose loose count reaches it while the two
    /// disagree is counted in f64. With exact counts `select_winner` fits only the hypotheses
    /// tied at the top (with loose ones it fitted every one near the top).
    pub fn contender_counts(&self, tight: Option<&KernelVoters>, hyps: &[Point]) -> Vec<u32> {
        let n = self.len();
        let (Some(loose), Some(tight)) = (self.loose_layout(), tight) else {
            return hyps
                .iter()
                .map(|&h| self.count_range(h, 0, n) as u32)
                .collect();
        };
        let rel: Vec<[f32; 2]> = hyps.iter().map(|&h| self.relative(h)).collect();
        let (mut hi, mut lo) = (vec![0u32; hyps.len()], vec![0u32; hyps.len()]);
        kernel::count_range_pair(loose, tight, 0..n, &rel, &mut hi, &mut lo);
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
        let (Some(loose), Some(tight)) = (self.loose_layout(), tight) else {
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
                kernel::count_range_pair(loose, tight, range.clone(), &rel, &mut hi, &mut lo);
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
    /// loose and tight bounds, and the f64 test for the hypotheses where they disagree. The
    /// caller's `hyps` size the output: an error naming them when it does not fit.
    pub fn scores(&self, hyps: &[Point]) -> Result<Vec<i64>, VoteError> {
        let mut out: Vec<i64> = try_zeroed(hyps.len(), "hyps")?;
        let Some(loose) = self.loose_layout() else {
            out.par_iter_mut()
                .zip(hyps.par_iter())
                .for_each(|(o, &h)| *o = self.count_inliers(h));
            return Ok(out);
        };
        let tight = self.kernel_voters(-1.0)?;
        out.par_chunks_mut(HYPOTHESES_PER_TASK)
            .zip(hyps.par_chunks(HYPOTHESES_PER_TASK))
            .for_each(|(o, h)| {
                let mut lo = vec![0u32; h.len()];
                let mut hi = vec![0u32; h.len()];
                self.kernel_counts(&tight, h, &mut lo);
                self.kernel_counts(loose, h, &mut hi);
                for j in 0..h.len() {
                    o[j] = if lo[j] == hi[j] {
                        lo[j] as i64
                    } else {
                        self.count_inliers(h[j])
                    };
                }
            });
        Ok(out)
    }
}

#[inline(always)]
fn count_range_portable(v: &Voters, h: Point, start: usize, end: usize) -> i64 {
    let (hx, hy) = (h[0], h[1]);
    // Zipped slices, not indices: no bounds checks, so the loop vectorises.
    let [x, y, _, lo2, hi2] = v.columns();
    let (x, y) = (&x[start..end], &y[start..end]);
    let (lo2, hi2) = (&lo2[start..end], &hi2[start..end]);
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
fn count_range_avx2(v: &Voters, h: Point, start: usize, end: usize) -> i64 {
    count_range_portable(v, h, start, end)
}

/// Eight f64 lanes where the CPU has them; same arithmetic, so the same counts.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn count_range_avx512(v: &Voters, h: Point, start: usize, end: usize) -> i64 {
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
    Voters::new(points, radii, threshold)?.scores(hyps)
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
            let v = Voters::new(&points, &radii, 0.4).unwrap();
            let mut loose = vec![0u32; hyps.len()];
            v.loose_counts(&hyps, &mut loose);
            let exact: Vec<i64> = hyps.iter().map(|&h| v.count_inliers(h)).collect();
            let naive_counts: Vec<i64> = hyps
                .iter()
                .map(|&h| naive(h, &points, &radii, 0.4))
                .collect();
            assert!(exact.iter().zip(&loose).all(|(&e, &l)| l as i64 >= e));
            assert_eq!(v.scores(&hyps).unwrap(), exact);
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
        let v = Voters::new(&points, &radii, 0.4).unwrap();
        let rel: Vec<[f32; 2]> = hyps.iter().map(|&h| v.relative(h)).collect();
        let exact: Vec<i64> = hyps.iter().map(|&h| v.count_inliers(h)).collect();
        for isa in [
            kernel::Isa::Avx512,
            kernel::Isa::Avx2,
            kernel::Isa::Portable,
        ] {
            let mut loose = vec![0u32; hyps.len()];
            kernel::count_on(isa, v.loose_layout().unwrap(), &rel, &mut loose);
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
