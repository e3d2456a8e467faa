//! Triplets of voters -> three keypoint hypotheses each (KDFNet, Sec. III-B).

use crate::alloc::try_vec;
use crate::circle::{pair_hypothesis, COINCIDENT_EPS};
use crate::error::VoteError;
use crate::Point;

/// Hypothesis 3t + j of triplet t = (i1, i2, i3) comes from pair j of
/// (i1, i2 | i3), (i2, i3 | i1), (i3, i1 | i2); the third circle picks one of the pair's two
/// intersections. Coincident centres give `[NaN, NaN]`, which no voter supports.
#[inline]
pub fn triplet_hypotheses(points: &[Point], radii: &[f64], t: [usize; 3]) -> [Point; 3] {
    let [i1, i2, i3] = t;
    let h = |a: usize, b: usize, c: usize| {
        pair_hypothesis(
            points[a], radii[a], points[b], radii[b], points[c], radii[c],
        )
        .unwrap_or([f64::NAN, f64::NAN])
    };
    [h(i1, i2, i3), h(i2, i3, i1), h(i3, i1, i2)]
}

/// Pairs gathered per batch of [`extend_hypotheses`]: enough for the vector loop, small enough
/// for the L1 cache.
const BATCH_PAIRS: usize = 3 * 64;

/// Append the hypotheses of `triplets` to `out` in order (3 per triplet, as
/// [`triplet_hypotheses`] gives them, bit for bit): the pairs are gathered into arrays and
/// computed branch-free, so the square roots and divisions run in SIMD lanes (AVX-512 or AVX2
/// where the CPU has them) instead of one hypothesis at a time.
pub fn extend_hypotheses(
    points: &[Point],
    radii: &[f64],
    triplets: impl Iterator<Item = [usize; 3]>,
    out: &mut Vec<Point>,
) {
    let mut pairs = PairBatch::default();
    for t in triplets {
        let [i1, i2, i3] = t;
        for (a, b, c) in [(i1, i2, i3), (i2, i3, i1), (i3, i1, i2)] {
            pairs.push(
                points[a], radii[a], points[b], radii[b], points[c], radii[c],
            );
        }
        if pairs.len() >= BATCH_PAIRS {
            pairs.solve_into(out);
        }
    }
    pairs.solve_into(out);
}

/// Circle pairs (c1, r1), (c2, r2) and their third circles (c3, r3), structure of arrays.
#[derive(Default)]
struct PairBatch {
    v: [Vec<f64>; 9],
    hx: Vec<f64>,
    hy: Vec<f64>,
}

impl PairBatch {
    fn len(&self) -> usize {
        self.v[0].len()
    }

    fn push(&mut self, c1: Point, r1: f64, c2: Point, r2: f64, c3: Point, r3: f64) {
        for (v, x) in self
            .v
            .iter_mut()
            .zip([c1[0], c1[1], r1, c2[0], c2[1], r2, c3[0], c3[1], r3])
        {
            v.push(x);
        }
    }

    /// Append the batch's hypotheses to `out` and empty it.
    fn solve_into(&mut self, out: &mut Vec<Point>) {
        let n = self.len();
        self.hx.resize(n, 0.0);
        self.hy.resize(n, 0.0);
        solve_pairs(&self.v, &mut self.hx, &mut self.hy);
        out.extend(self.hx.iter().zip(&self.hy).map(|(&x, &y)| [x, y]));
        for v in &mut self.v {
            v.clear();
        }
    }
}

fn solve_pairs(v: &[Vec<f64>; 9], hx: &mut [f64], hy: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: `solve_pairs_avx512` needs only AVX-512F, which the CPU has (checked just
            // above).
            return unsafe { solve_pairs_avx512(v, hx, hy) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `solve_pairs_avx2` needs only AVX2, which the CPU has (checked just above).
            return unsafe { solve_pairs_avx2(v, hx, hy) };
        }
    }
    solve_pairs_portable(v, hx, hy)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn solve_pairs_avx512(v: &[Vec<f64>; 9], hx: &mut [f64], hy: &mut [f64]) {
    solve_pairs_portable(v, hx, hy)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn solve_pairs_avx2(v: &[Vec<f64>; 9], hx: &mut [f64], hy: &mut [f64]) {
    solve_pairs_portable(v, hx, hy)
}

/// [`crate::circle::pair_hypothesis`] without branches: every case is computed and the right one
/// selected, with the same operations in the same order, so the results are the same bits.
#[inline(always)]
fn solve_pairs_portable(v: &[Vec<f64>; 9], hx: &mut [f64], hy: &mut [f64]) {
    let n = hx.len();
    let [x1, y1, r1, x2, y2, r2, x3, y3, r3] = v;
    let (x1, y1, r1, x2, y2, r2) = (&x1[..n], &y1[..n], &r1[..n], &x2[..n], &y2[..n], &r2[..n]);
    let (x3, y3, r3, hy) = (&x3[..n], &y3[..n], &r3[..n], &mut hy[..n]);
    for i in 0..n {
        let dx = x2[i] - x1[i];
        let dy = y2[i] - y1[i];
        let d = (dx * dx + dy * dy).sqrt();
        let (ux, uy) = (dx / d, dy / d);
        let a = (d * d + r1[i] * r1[i] - r2[i] * r2[i]) / (2.0 * d);
        let h2 = r1[i] * r1[i] - a * a;
        let h = h2.max(0.0).sqrt();
        let bx = x1[i] + a * ux;
        let by = y1[i] + a * uy;
        let (ax_, ay_) = (bx - h * uy, by + h * ux);
        let (bx_, by_) = (bx + h * uy, by - h * ux);
        let res = |px: f64, py: f64| {
            let (ex, ey) = (px - x3[i], py - y3[i]);
            ((ex * ex + ey * ey).sqrt() - r3[i]).abs()
        };
        let second = res(bx_, by_) < res(ax_, ay_);
        let (tx, ty) = if second { (bx_, by_) } else { (ax_, ay_) };
        let t = if d > r1[i] + r2[i] {
            0.5 * (d + r1[i] - r2[i])
        } else if r1[i] >= r2[i] {
            0.5 * (d + r1[i] + r2[i])
        } else {
            0.5 * (d - r1[i] - r2[i])
        };
        let (cx, cy) = (x1[i] + t * ux, y1[i] + t * uy);
        let (px, py) = if d < COINCIDENT_EPS {
            (f64::NAN, f64::NAN)
        } else if h2 >= 0.0 {
            (tx, ty)
        } else {
            (cx, cy)
        };
        hx[i] = px;
        hy[i] = py;
    }
}

/// All 3N hypotheses of N triplets, checking that the arrays agree and every index is in range.
pub fn hypotheses(
    points: &[Point],
    radii: &[f64],
    triplets: &[[i64; 3]],
) -> Result<Vec<Point>, VoteError> {
    if radii.len() != points.len() {
        return Err(VoteError::Shape {
            arg: "radii",
            expected: format!("({},) to match points", points.len()),
            got: format!("({},)", radii.len()),
        });
    }
    let n = points.len();
    // the caller's triplets size these two: fallible, an error rather than an abort
    let mut checked = try_vec(triplets.len(), "triplets")?;
    for t in triplets {
        let mut idx = [0usize; 3];
        for (slot, &i) in idx.iter_mut().zip(t) {
            if i < 0 || i as usize >= n {
                return Err(VoteError::IndexOutOfRange {
                    arg: "triplets",
                    index: i,
                    len: n,
                });
            }
            *slot = i as usize;
        }
        checked.push(idx);
    }
    let mut out = try_vec(3 * triplets.len(), "triplets")?;
    extend_hypotheses(points, radii, checked.into_iter(), &mut out);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_circles_give_the_keypoint_three_times() {
        let k: Point = [3.5, -2.0];
        let points: [Point; 3] = [[0.0, 0.0], [10.0, 1.0], [4.0, 7.0]];
        let radii: Vec<f64> = points
            .iter()
            .map(|p| ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt())
            .collect();
        let hyps = hypotheses(&points, &radii, &[[0, 1, 2]]).unwrap();
        assert_eq!(hyps.len(), 3);
        for h in hyps {
            assert!(
                (h[0] - k[0]).abs() < 1e-9 && (h[1] - k[1]).abs() < 1e-9,
                "{h:?}"
            );
        }
    }

    #[test]
    fn coincident_pair_gives_nan_only_for_that_pair() {
        let points = [[1.0, 1.0], [1.0, 1.0], [5.0, 1.0]];
        let radii = [2.0, 2.0, 2.0];
        let hyps = hypotheses(&points, &radii, &[[0, 1, 2]]).unwrap();
        assert!(hyps[0][0].is_nan() && hyps[0][1].is_nan());
        assert!(hyps[1][0].is_finite() && hyps[2][0].is_finite());
    }

    #[test]
    fn collinear_voters_give_a_mirror_image_pair() {
        // Voters on the x axis cannot tell y from -y: the hypothesis is one of the two mirrors.
        let k: Point = [4.0, 3.0];
        let points: [Point; 3] = [[0.0, 0.0], [2.0, 0.0], [9.0, 0.0]];
        let radii: Vec<f64> = points
            .iter()
            .map(|p| ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt())
            .collect();
        for h in hypotheses(&points, &radii, &[[0, 1, 2]]).unwrap() {
            assert!(
                (h[0] - 4.0).abs() < 1e-9 && ((h[1].abs() - 3.0).abs() < 1e-9),
                "{h:?}"
            );
        }
    }

    #[test]
    fn the_batched_hypotheses_are_the_scalar_ones_bit_for_bit() {
        // Pseudo-random voters with every case: crossing, tangent, separate, nested, coincident.
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut points: Vec<Point> = (0..300)
            .map(|_| [(next() * 40.0).round(), (next() * 40.0).round()])
            .collect();
        points[7] = points[3]; // coincident centres
        let radii: Vec<f64> = (0..300)
            .map(|i| if i % 17 == 0 { 0.0 } else { next() * 50.0 })
            .collect();
        let triplets: Vec<[usize; 3]> = (0..1000)
            .map(|i| [(i * 7) % 300, (i * 13 + 1) % 300, (i * 29 + 2) % 300])
            .chain([[3, 7, 9]])
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        let want: Vec<Point> = triplets
            .iter()
            .flat_map(|&t| triplet_hypotheses(&points, &radii, t))
            .collect();
        let mut got = Vec::new();
        extend_hypotheses(&points, &radii, triplets.iter().copied(), &mut got);
        assert_eq!(got.len(), want.len());
        let bits = |p: &Point| [p[0].to_bits(), p[1].to_bits()];
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            let same = bits(g) == bits(w) || (g[0].is_nan() && w[0].is_nan() && g[1].is_nan());
            assert!(same, "hypothesis {i}: {g:?} vs {w:?}");
        }
        assert!(
            got.iter().any(|p| p[0].is_nan()),
            "a coincident pair was in the test"
        );
    }

    #[test]
    fn bad_indices_and_lengths_are_errors() {
        let points = [[0.0, 0.0]; 3];
        assert!(matches!(
            hypotheses(&points, &[1.0; 3], &[[0, 1, 3]]),
            Err(VoteError::IndexOutOfRange { index: 3, .. })
        ));
        assert!(matches!(
            hypotheses(&points, &[1.0; 3], &[[0, -1, 2]]),
            Err(VoteError::IndexOutOfRange { index: -1, .. })
        ));
        assert!(matches!(
            hypotheses(&points, &[1.0; 2], &[[0, 1, 2]]),
            Err(VoteError::Shape { arg: "radii", .. })
        ));
    }
}
