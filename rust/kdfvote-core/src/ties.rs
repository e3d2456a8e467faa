//! Ties on every voter, the exact-field case, decided without scoring each tied hypothesis.
//!
//! On exact or near-exact fields thousands of hypotheses lie within a fraction of a pixel of the
//! keypoint and every voter supports each of them; the tie-break then compares
//! S(h) = Σ (‖h − p‖ − D)² over all voters. S is smooth away from the voters, so around a centre
//! c (the median of the tied hypotheses) it is a quadratic Q(δ) = S₀ + g·δ + ½ δᵀHδ, δ = h − c,
//! up to a third-order remainder we bound per voter (below). Each hypothesis then gets an interval
//! [Q − B, Q + B] in O(1); only those whose interval reaches the smallest upper bound are scored
//! exactly (`winner.rs`). Voters within [`NEAR`] of c, where S is not smooth, are added exactly.
//!
//! A hypothesis is *certified* to have every voter as inlier when max |s_c| + |δ| < θ, with
//! s = ‖c − p‖ − D (moving h by |δ| moves each residual by at most |δ|). The path applies only
//! when some hypothesis is certified: then the top count is all voters, and only hypotheses whose
//! loose count is all voters can win. Anything not certified is scored exactly.
//!
//! Remainder: along a unit direction, f = s² has f''' = 2(3 s′s″ + s s‴) with |s′| <= 1,
//! |s″| <= 1/ρ, |s‴| <= 3/ρ² at distance ρ >= d/2 from the voter (|δ| <= d/2), so
//! |R| <= (2/d + 4(|s_c| + |δ|)/d²) |δ|³.

use crate::alloc::try_vec;
use crate::error::VoteError;
use crate::voters::Voters;
use crate::Point;
use rayon::prelude::*;

/// Voters closer than this (px) to the centre are summed exactly for each hypothesis.
const NEAR: f64 = 1.0;
/// Hypotheses farther than this from the centre are scored exactly (keeps |δ| <= d/2).
const REACH: f64 = 0.25 * NEAR;
/// Relative allowance for f64 rounding in S and Q.
const SLACK: f64 = 1e-8;

/// The quadratic model of S around `c` over the voters farther than [`NEAR`].
struct Model {
    c: Point,
    s0: f64,
    g: [f64; 2],
    h: [[f64; 2]; 2],
    k1: f64,
    k2: f64,
    k3: f64,
    max_s: f64,
    near: Vec<usize>,
}

fn model(v: &Voters, c: Point) -> Model {
    let mut m = Model {
        c,
        s0: 0.0,
        g: [0.0; 2],
        h: [[0.0; 2]; 2],
        k1: 0.0,
        k2: 0.0,
        k3: 0.0,
        max_s: 0.0,
        near: Vec::new(),
    };
    for i in 0..v.len() {
        let (x, y, r) = v.voter(i);
        let (ax, ay) = (c[0] - x, c[1] - y);
        let d = (ax * ax + ay * ay).sqrt();
        let s = d - r;
        m.max_s = m.max_s.max(s.abs());
        if d < NEAR || d.is_nan() {
            m.near.push(i);
            continue;
        }
        let (ux, uy) = (ax / d, ay / d);
        m.s0 += s * s;
        m.g[0] += 2.0 * s * ux;
        m.g[1] += 2.0 * s * uy;
        // ∇²(s²) = 2 (u uᵀ + s (I − u uᵀ) / d)
        let w = s / d;
        m.h[0][0] += 2.0 * (ux * ux + w * (1.0 - ux * ux));
        m.h[1][1] += 2.0 * (uy * uy + w * (1.0 - uy * uy));
        m.h[0][1] += 2.0 * (ux * uy - w * ux * uy);
        m.k1 += 2.0 / d;
        m.k2 += 4.0 * s.abs() / (d * d);
        m.k3 += 4.0 / (d * d);
    }
    m.h[1][0] = m.h[0][1];
    m
}

/// Bounds on S(h) for a certified hypothesis, or None when h is not certified.
fn interval(m: &Model, v: &Voters, h: Point) -> Option<(f64, f64)> {
    let t = v.threshold();
    let (dx, dy) = (h[0] - m.c[0], h[1] - m.c[1]);
    let nd = (dx * dx + dy * dy).sqrt();
    if !(nd <= REACH && m.max_s + nd < t - 1e-9 * (1.0 + t)) {
        return None;
    }
    let near: f64 = m
        .near
        .iter()
        .map(|&i| {
            let (x, y, r) = v.voter(i);
            let (ax, ay) = (h[0] - x, h[1] - y);
            let s = (ax * ax + ay * ay).sqrt() - r;
            s * s
        })
        .sum();
    let lin = m.g[0] * dx + m.g[1] * dy;
    let quad = 0.5 * (m.h[0][0] * dx * dx + 2.0 * m.h[0][1] * dx * dy + m.h[1][1] * dy * dy);
    let q = m.s0 + lin + quad + near;
    let rest = (m.k1 + m.k2 + m.k3 * nd) * nd * nd * nd;
    let hnorm = m.h[0][0].abs() + 2.0 * m.h[0][1].abs() + m.h[1][1].abs();
    let scale = m.s0 + lin.abs() + 0.5 * hnorm * nd * nd + near;
    let slack = SLACK * scale + f64::MIN_POSITIVE;
    Some((q - rest - slack, q + rest + slack))
}

/// Median of finite values (upper median; NaN-free input assumed).
fn median(mut v: Vec<f64>) -> f64 {
    let k = v.len() / 2;
    v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    v[k]
}

/// The hypotheses that can still win when every voter may support the best one: those not
/// certified, and the certified ones whose lower bound reaches the smallest upper bound, ordered
/// by lower bound (likeliest winners first). None when no hypothesis is certified.
pub(crate) fn contenders(
    hyps: &[Point],
    loose: &[u32],
    v: &Voters,
) -> Result<Option<Vec<u32>>, VoteError> {
    let n = v.len() as u32;
    let count = loose.iter().filter(|&&c| c == n).count();
    // Fallible: with n_triplets near its bound these buffers are hundreds of MB.
    let mut tied: Vec<u32> = try_vec(count, "n_triplets")?;
    tied.extend((0..hyps.len() as u32).filter(|&i| loose[i as usize] == n));
    if tied.is_empty() {
        return Ok(None);
    }
    let c = [
        median(tied.iter().map(|&i| hyps[i as usize][0]).collect()),
        median(tied.iter().map(|&i| hyps[i as usize][1]).collect()),
    ];
    let m = model(v, c);
    let mut bounds: Vec<Option<(f64, f64)>> = try_vec(tied.len(), "n_triplets")?;
    tied.par_iter()
        .map(|&i| interval(&m, v, hyps[i as usize]))
        .collect_into_vec(&mut bounds);
    let best_upper = bounds
        .iter()
        .flatten()
        .map(|b| b.1)
        .fold(f64::INFINITY, f64::min);
    if best_upper == f64::INFINITY {
        return Ok(None);
    }
    let mut certified: Vec<(f64, u32)> = Vec::new();
    let mut rest: Vec<u32> = Vec::new();
    for (&i, b) in tied.iter().zip(&bounds) {
        match b {
            Some((lo, _)) if *lo <= best_upper => certified.push((*lo, i)),
            Some(_) => {}
            None => rest.push(i),
        }
    }
    certified.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    Ok(Some(
        certified.into_iter().map(|e| e.1).chain(rest).collect(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// (inlier count, Σ residual² over the inliers) of h, summed plainly (`winner::evaluate`
    /// sums the same terms in lanes, which differs by rounding far below the intervals' slack).
    fn evaluate(v: &Voters, h: Point) -> (i64, f64) {
        let inliers = (0..v.len()).filter(|&i| v.is_inlier(i, h));
        inliers.fold((0, 0.0), |(count, fit), i| {
            let (x, y, r) = v.voter(i);
            let s = ((h[0] - x).powi(2) + (h[1] - y).powi(2)).sqrt() - r;
            (count + 1, fit + s * s)
        })
    }

    #[test]
    fn intervals_contain_the_exact_sums() {
        // Exact circles around a keypoint inside the voters (some voters within NEAR of it).
        let k = [20.3, 17.6];
        let points: Vec<Point> = (0..1600)
            .map(|i| [(i % 40) as f64, (i / 40) as f64])
            .collect();
        let radii: Vec<f64> = points
            .iter()
            .map(|p| (((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt() as f32) as f64)
            .collect();
        let v = Voters::new(&points, &radii, 0.4).unwrap();
        let m = model(&v, [k[0] + 1e-4, k[1] - 2e-4]);
        assert!(!m.near.is_empty());
        let mut certified = 0;
        for j in 0..400 {
            let a = j as f64 * 2.399;
            let r = 0.3 * (j as f64 / 400.0).powi(3);
            let h = [k[0] + r * a.cos(), k[1] + r * a.sin()];
            let exact = evaluate(&v, h);
            if let Some((lo, hi)) = interval(&m, &v, h) {
                certified += 1;
                assert_eq!(exact.0, 1600);
                assert!(lo <= exact.1 && exact.1 <= hi, "{lo} {} {hi}", exact.1);
                // Tight enough to prune: the width is far below the spread of S near the keypoint.
                if r < 1e-3 {
                    assert!(hi - lo < 1e-6, "{}", hi - lo);
                }
            }
        }
        assert!(certified > 300);
    }
}
