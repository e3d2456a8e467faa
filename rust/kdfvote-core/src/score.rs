//! Inlier counting, the hot loop of the vote: every voter checks every hypothesis.
//!
//! A voter p with distance D supports h when | ‖h − p‖ − D | < θ. With d = ‖h − p‖ ≥ 0 that is
//! (D − θ)² < d² < (D + θ)² (the lower bound dropped when D < θ), which needs no square root; the
//! bounds are computed once per voter.

use crate::error::VoteError;
use crate::Point;
use rayon::prelude::*;

/// Hypotheses scored per rayon task: large enough to amortise scheduling, small enough to balance.
const HYPOTHESES_PER_TASK: usize = 64;

/// Voters laid out for the inlier kernel (structure of arrays, so the loop vectorises).
#[derive(Debug, Clone)]
pub struct Voters {
    x: Vec<f64>,
    y: Vec<f64>,
    r: Vec<f64>,
    lo2: Vec<f64>,
    hi2: Vec<f64>,
}

impl Voters {
    pub fn new(points: &[Point], radii: &[f64], threshold: f64) -> Self {
        let lo2 = radii
            .iter()
            .map(|&r| {
                if r > threshold {
                    (r - threshold).powi(2)
                } else {
                    -1.0
                }
            })
            .collect();
        let hi2 = radii.iter().map(|&r| (r + threshold).powi(2)).collect();
        Voters {
            x: points.iter().map(|p| p[0]).collect(),
            y: points.iter().map(|p| p[1]).collect(),
            r: radii.to_vec(),
            lo2,
            hi2,
        }
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Whether voter i supports h.
    #[inline]
    pub fn is_inlier(&self, i: usize, h: Point) -> bool {
        let dx = h[0] - self.x[i];
        let dy = h[1] - self.y[i];
        let d2 = dx * dx + dy * dy;
        d2 > self.lo2[i] && d2 < self.hi2[i]
    }

    /// Number of voters supporting h (0 for a NaN hypothesis).
    #[inline]
    pub fn count_inliers(&self, h: Point) -> i64 {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { count_inliers_avx512(self, h) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { count_inliers_avx2(self, h) };
            }
        }
        count_inliers_portable(self, h)
    }

    /// Σ (‖h − p‖ − D_p)² over the inliers of h: how well its supporters fit it.
    pub fn inlier_sq_residuals(&self, h: Point) -> f64 {
        let mut sum = 0.0;
        for i in 0..self.len() {
            if self.is_inlier(i, h) {
                let d = ((h[0] - self.x[i]).powi(2) + (h[1] - self.y[i]).powi(2)).sqrt();
                sum += (d - self.r[i]).powi(2);
            }
        }
        sum
    }

    /// Inlier counts of four hypotheses in one pass over the voters (each voter is loaded once).
    #[inline]
    pub fn count_inliers4(&self, h: [Point; 4]) -> [i64; 4] {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { count4_avx512(self, h) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { count4_avx2(self, h) };
            }
        }
        count4_portable(self, h)
    }

    /// Scores of many hypotheses, in parallel on the current rayon pool.
    pub fn scores(&self, hyps: &[Point]) -> Vec<i64> {
        let mut out = vec![0i64; hyps.len()];
        out.par_chunks_mut(HYPOTHESES_PER_TASK)
            .zip(hyps.par_chunks(HYPOTHESES_PER_TASK))
            .for_each(|(o, h)| {
                let mut o4 = o.chunks_exact_mut(4);
                let mut h4 = h.chunks_exact(4);
                for (o, h) in (&mut o4).zip(&mut h4) {
                    o.copy_from_slice(&self.count_inliers4([h[0], h[1], h[2], h[3]]));
                }
                for (o, &h) in o4.into_remainder().iter_mut().zip(h4.remainder()) {
                    *o = self.count_inliers(h);
                }
            });
        out
    }
}

#[inline(always)]
fn count_inliers_portable(v: &Voters, h: Point) -> i64 {
    let (hx, hy) = (h[0], h[1]);
    let mut n = 0i64;
    for (((&x, &y), &lo2), &hi2) in v.x.iter().zip(&v.y).zip(&v.lo2).zip(&v.hi2) {
        let dx = hx - x;
        let dy = hy - y;
        let d2 = dx * dx + dy * dy;
        n += ((d2 > lo2) & (d2 < hi2)) as i64;
    }
    n
}

#[inline(always)]
fn count4_portable(v: &Voters, h: [Point; 4]) -> [i64; 4] {
    let mut n = [0i64; 4];
    for (((&x, &y), &lo2), &hi2) in v.x.iter().zip(&v.y).zip(&v.lo2).zip(&v.hi2) {
        for j in 0..4 {
            let dx = h[j][0] - x;
            let dy = h[j][1] - y;
            let d2 = dx * dx + dy * dy;
            n[j] += ((d2 > lo2) & (d2 < hi2)) as i64;
        }
    }
    n
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn count4_avx2(v: &Voters, h: [Point; 4]) -> [i64; 4] {
    count4_portable(v, h)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn count4_avx512(v: &Voters, h: [Point; 4]) -> [i64; 4] {
    count4_portable(v, h)
}

/// The same loop compiled for AVX2; chosen at run time so the wheel still runs on older CPUs.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn count_inliers_avx2(v: &Voters, h: Point) -> i64 {
    count_inliers_portable(v, h)
}

/// Eight f64 lanes where the CPU has them; same arithmetic, so the same counts.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn count_inliers_avx512(v: &Voters, h: Point) -> i64 {
    count_inliers_portable(v, h)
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
    fn blocked_kernel_matches_single_kernel() {
        let points: Vec<Point> = (0..101).map(|i| [(i % 9) as f64, (i / 9) as f64]).collect();
        let radii: Vec<f64> = (0..101).map(|i| (i % 7) as f64).collect();
        let v = Voters::new(&points, &radii, 0.5);
        // 11 hypotheses: two blocks of four and a remainder of three.
        let hyps: Vec<Point> = (0..11)
            .map(|i| [i as f64 * 0.7, 3.0 - i as f64 * 0.3])
            .collect();
        let want: Vec<i64> = hyps.iter().map(|&h| v.count_inliers(h)).collect();
        assert_eq!(v.scores(&hyps), want);
        assert!(want.iter().any(|&c| c > 0));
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
    fn bad_threshold_is_an_error() {
        for t in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(score(&[], &[], &[], t).is_err());
        }
    }
}
