//! Least-squares refinement of a winning hypothesis, and the 2×2 covariance of the result.
//!
//! Two residuals ([`Refinement`]): the distance's own, ‖h − p‖ − D_p, on the winner's inliers
//! ([`refine_winner`]), for fields whose errors are alike in pixels (analytic fields, noise of a
//! fixed size); or its logarithm, ln ‖h − p‖ − ln D_p, over all voters with Cauchy weights
//! ([`refine_log`]), for a network that regresses t = ln(D / r): its errors are alike in t, so in
//! pixels they grow with the distance, and near voters should count for more.

use crate::error::VoteError;
use crate::Point;
use nalgebra::{Matrix2, Vector2};

/// Which refinement a vote runs on its winners.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refinement {
    Off,
    /// Gauss-Newton on the distance residuals of the winner's inliers ([`refine_winner`]).
    Distance,
    /// Robust Gauss-Newton on log-distance residuals over all voters ([`refine_log`]).
    Log,
}

impl Refinement {
    /// The refinement named `name` ("none", "distance" or "log").
    pub fn parse(name: &str) -> Result<Self, VoteError> {
        match name {
            "none" => Ok(Refinement::Off),
            "distance" => Ok(Refinement::Distance),
            "log" => Ok(Refinement::Log),
            other => Err(VoteError::Parameter {
                arg: "refine",
                expected: "'none', 'distance' or 'log'",
                got: format!("{other:?}"),
            }),
        }
    }

    pub fn is_on(self) -> bool {
        self != Refinement::Off
    }
}

const MAX_ITERATIONS: usize = 20;
const STEP_TOLERANCE: f64 = 1e-10;

/// A refined keypoint and its covariance σ² (JᵀJ)⁻¹, σ² the residual variance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    pub point: Point,
    /// Infinite entries when the inliers do not pin the point down (fewer than 3, or all on a
    /// line through the keypoint): the point is then left where the vote put it.
    pub covariance: [[f64; 2]; 2],
}

fn cost(h: &Vector2<f64>, points: &[Point], radii: &[f64]) -> f64 {
    points
        .iter()
        .zip(radii)
        .map(|(p, &r)| ((h - Vector2::new(p[0], p[1])).norm() - r).powi(2))
        .sum()
}

/// Normal equations JᵀJ and Jᵀr at h.
fn normal_equations(
    h: &Vector2<f64>,
    points: &[Point],
    radii: &[f64],
) -> (Matrix2<f64>, Vector2<f64>) {
    let mut jtj = Matrix2::zeros();
    let mut jtr = Vector2::zeros();
    for (p, &r) in points.iter().zip(radii) {
        let diff = h - Vector2::new(p[0], p[1]);
        let d = diff.norm();
        if d < 1e-12 {
            continue; // gradient undefined at the voter itself
        }
        let j = diff / d;
        jtj += j * j.transpose();
        jtr += j * (d - r);
    }
    (jtj, jtr)
}

const UNDETERMINED: [[f64; 2]; 2] = [
    [f64::INFINITY, f64::INFINITY],
    [f64::INFINITY, f64::INFINITY],
];

/// Refine `start` on the inlier voters (points, radii).
pub fn refine(start: Point, points: &[Point], radii: &[f64]) -> Refined {
    let n = points.len();
    let unrefined = Refined {
        point: start,
        covariance: UNDETERMINED,
    };
    if n < 3 || !start[0].is_finite() || !start[1].is_finite() {
        return unrefined;
    }
    let mut h = Vector2::new(start[0], start[1]);
    let mut c = cost(&h, points, radii);
    for _ in 0..MAX_ITERATIONS {
        let (jtj, jtr) = normal_equations(&h, points, radii);
        let Some(step) = jtj.try_inverse().map(|inv| -(inv * jtr)) else {
            break;
        };
        // Halve a step that does not lower the cost (Gauss-Newton can overshoot far from h*).
        let mut t = 1.0;
        let mut accepted = false;
        while t > 1e-4 {
            let candidate = h + step * t;
            let cc = cost(&candidate, points, radii);
            if cc <= c {
                h = candidate;
                c = cc;
                accepted = true;
                break;
            }
            t *= 0.5;
        }
        if !accepted || step.norm() * t < STEP_TOLERANCE {
            break;
        }
    }
    let (jtj, _) = normal_equations(&h, points, radii);
    // A near-singular JᵀJ (voters on a line through h) leaves one direction unconstrained.
    let eig = jtj.symmetric_eigenvalues();
    if eig.min() <= 1e-9 * eig.max().max(1e-300) {
        return unrefined;
    }
    let Some(inv) = jtj.try_inverse() else {
        return unrefined;
    };
    let sigma2 = c / (n as f64 - 2.0);
    let cov = inv * sigma2;
    Refined {
        point: [h[0], h[1]],
        covariance: [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
    }
}

/// Band, in thresholds, of the second refinement round. The winner's inliers are selected around
/// an estimate that is itself off by a fraction of a pixel, which biases the first fit towards it;
/// re-selecting around the refined point with a wider band (the field's noise is often wider than
/// the vote's threshold) removes most of that bias (see the README's refinement numbers).
pub const SECOND_ROUND_BAND: f64 = 2.0;

fn within(h: Point, points: &[Point], radii: &[f64], band: f64) -> (Vec<Point>, Vec<f64>) {
    points
        .iter()
        .zip(radii)
        .filter(|(p, &r)| (((h[0] - p[0]).powi(2) + (h[1] - p[1]).powi(2)).sqrt() - r).abs() < band)
        .map(|(p, &r)| (*p, r))
        .unzip()
}

/// Refine a vote's winner: Gauss-Newton on its inliers (residual < threshold), then again on the
/// voters within [`SECOND_ROUND_BAND`] thresholds of the refined point.
pub fn refine_winner(winner: Point, points: &[Point], radii: &[f64], threshold: f64) -> Refined {
    let (ip, ir) = within(winner, points, radii, threshold);
    let first = refine(winner, &ip, &ir);
    if first.covariance[0][0].is_infinite() {
        return first;
    }
    let (ip, ir) = within(first.point, points, radii, SECOND_ROUND_BAND * threshold);
    let second = refine(first.point, &ip, &ir);
    if second.covariance[0][0].is_infinite() {
        first
    } else {
        second
    }
}

/// Scale of the log refinement's Cauchy weights, in log units: a voter whose distance is 10 %
/// off the refined point's counts half.
pub const LOG_SCALE: f64 = 0.1;

/// The log refinement stops when a step moves the point by less than this (pixels).
const LOG_STEP_TOLERANCE: f64 = 1e-5;

/// At most this many reweighted steps: IRLS converges linearly, ~10 steps from a vote's winner
/// on learned fields; beyond that the field is garbage and more steps only cost time.
const LOG_MAX_ITERATIONS: usize = 12;

/// Its line search halves a step at most four times (every try is a pass over all voters; on
/// garbage fields, where no step helps, the search would otherwise dominate the vote).
const LOG_MIN_STEP: f64 = 0.05;

/// Everything the log refinement needs at one point, from one pass over the voters: the Cauchy
/// cost Σ ln(1 + (r / LOG_SCALE)²), the weighted normal equations Σ w J Jᵀ and Σ w J r, and
/// Σ w, Σ w r² (r = ln ‖h − p‖ − ln D, w = 1 / (1 + (r / LOG_SCALE)²), J = ∂r/∂h).
struct LogPass {
    cost: f64,
    jtj: Matrix2<f64>,
    jtr: Vector2<f64>,
    sw: f64,
    swr2: f64,
}

/// One pass at h. `ln_d` holds ln D per voter, NaN where D ≤ 0 (no logarithm: left out); voters
/// at h itself (the gradient is undefined) are left out too.
fn log_pass(h: &Vector2<f64>, points: &[Point], ln_d: &[f64]) -> LogPass {
    let mut out = LogPass {
        cost: 0.0,
        jtj: Matrix2::zeros(),
        jtr: Vector2::zeros(),
        sw: 0.0,
        swr2: 0.0,
    };
    for (p, &ld) in points.iter().zip(ln_d) {
        let diff = h - Vector2::new(p[0], p[1]);
        let n2 = diff.norm_squared();
        if n2 < 1e-24 || ld.is_nan() {
            continue;
        }
        let r = 0.5 * n2.ln() - ld;
        let u2 = (r / LOG_SCALE).powi(2);
        let w = 1.0 / (1.0 + u2);
        let j = diff / n2;
        out.cost += u2.ln_1p();
        out.jtj += j * j.transpose() * w;
        out.jtr += j * (w * r);
        out.sw += w;
        out.swr2 += w * r * r;
    }
    out
}

/// Refine `start` on all voters by iteratively reweighted Gauss-Newton on the log residuals
/// ln ‖h − p‖ − ln D_p with Cauchy weights of scale [`LOG_SCALE`] (far-off voters fade out, so no
/// inlier band is needed), each step halved until the Cauchy cost does not rise. The covariance
/// is σ² (Jᵀ W J)⁻¹ with σ² = Σ w r² / (Σ w − 2).
pub fn refine_log(start: Point, points: &[Point], radii: &[f64]) -> Refined {
    let unrefined = Refined {
        point: start,
        covariance: UNDETERMINED,
    };
    if points.len() < 3 || !start[0].is_finite() || !start[1].is_finite() {
        return unrefined;
    }
    let ln_d: Vec<f64> = radii
        .iter()
        .map(|&d| if d > 0.0 { d.ln() } else { f64::NAN })
        .collect();
    let mut h = Vector2::new(start[0], start[1]);
    let mut at = log_pass(&h, points, &ln_d);
    for _ in 0..LOG_MAX_ITERATIONS {
        let Some(step) = at.jtj.try_inverse().map(|inv| -(inv * at.jtr)) else {
            break;
        };
        let mut t = 1.0;
        let mut accepted = false;
        while t > LOG_MIN_STEP {
            let candidate = h + step * t;
            let there = log_pass(&candidate, points, &ln_d);
            if there.cost <= at.cost {
                (h, at, accepted) = (candidate, there, true);
                break;
            }
            t *= 0.5;
        }
        if !accepted || step.norm() * t < LOG_STEP_TOLERANCE {
            break;
        }
    }
    let eig = at.jtj.symmetric_eigenvalues();
    if at.sw <= 2.0 || eig.min() <= 1e-9 * eig.max().max(1e-300) {
        return unrefined;
    }
    let Some(inv) = at.jtj.try_inverse() else {
        return unrefined;
    };
    let cov = inv * (at.swr2 / (at.sw - 2.0));
    Refined {
        point: [h[0], h[1]],
        covariance: [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Voters on a grid around k with distances scaled by exp(noise): multiplicative noise, the
    /// kind a network regressing ln D makes, plus `outliers` voters with random distances.
    fn log_noisy(k: Point, noise: f64, outliers: usize) -> (Vec<Point>, Vec<f64>) {
        let mut points = Vec::new();
        let mut radii = Vec::new();
        for i in 0..400usize {
            let p = [(i % 20) as f64 * 3.0, (i / 20) as f64 * 3.0];
            let d = ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt();
            let e = noise * ((i * 7919 % 17) as f64 / 8.0 - 1.0);
            radii.push(if i < outliers {
                (i * 104729 % 50) as f64 + 1.0
            } else {
                d * e.exp()
            });
            points.push(p);
        }
        (points, radii)
    }

    #[test]
    fn log_refinement_is_exact_on_exact_fields() {
        let k: Point = [31.3, 27.8];
        let (points, radii) = log_noisy(k, 0.0, 0);
        let r = refine_log([32.5, 27.0], &points, &radii);
        assert!((r.point[0] - k[0]).abs() < 1e-8 && (r.point[1] - k[1]).abs() < 1e-8);
        assert!(r.covariance[0][0].abs() < 1e-12);
    }

    #[test]
    fn log_refinement_ignores_outliers_and_beats_the_distance_one_on_relative_noise() {
        let k: Point = [31.3, 27.8];
        let (points, radii) = log_noisy(k, 0.05, 40);
        let start = [32.0, 27.0];
        let log = refine_log(start, &points, &radii);
        let lin = refine_winner(start, &points, &radii, 2.0);
        let err = |p: Point| ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt();
        assert!(err(log.point) < 0.1, "{log:?}");
        assert!(err(log.point) < err(lin.point), "{log:?} vs {lin:?}");
        assert!(log.covariance[0][0] > 0.0 && log.covariance[1][1] > 0.0);
    }

    #[test]
    fn log_refinement_leaves_undetermined_points() {
        let r = refine_log([1.0, 2.0], &[[0.0, 0.0], [1.0, 0.0]], &[1.0, 1.0]);
        assert_eq!(r.point, [1.0, 2.0]);
        assert!(r.covariance[0][0].is_infinite());
        let r = refine_log([1.0, 2.0], &[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], &[0.0; 3]);
        assert!(r.covariance[0][0].is_infinite(), "no voter has a logarithm");
    }

    #[test]
    fn refinement_names_parse() {
        assert_eq!(Refinement::parse("log").unwrap(), Refinement::Log);
        assert_eq!(Refinement::parse("distance").unwrap(), Refinement::Distance);
        assert!(!Refinement::parse("none").unwrap().is_on());
        assert!(Refinement::parse("yes").is_err());
    }

    #[test]
    fn recovers_keypoint_from_noisy_circles() {
        let k: Point = [20.3, 11.7];
        let mut points = Vec::new();
        let mut radii = Vec::new();
        for i in 0..100 {
            let p = [(i % 10) as f64 * 3.0, (i / 10) as f64 * 2.0];
            let d = ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt();
            // Deterministic zero-mean perturbation.
            radii.push(d + 0.3 * ((i * 7919 % 13) as f64 / 6.0 - 1.0));
            points.push(p);
        }
        let r = refine([k[0] + 0.8, k[1] - 0.6], &points, &radii);
        assert!(
            (r.point[0] - k[0]).abs() < 0.1 && (r.point[1] - k[1]).abs() < 0.1,
            "{r:?}"
        );
        assert!(r.covariance[0][0] > 0.0 && r.covariance[1][1] > 0.0);
        assert!((r.covariance[0][1] - r.covariance[1][0]).abs() < 1e-12);
    }

    #[test]
    fn exact_circles_give_zero_covariance() {
        let k: Point = [5.0, 5.0];
        let points: [Point; 4] = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [7.0, 3.0]];
        let radii: Vec<f64> = points
            .iter()
            .map(|p| ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt())
            .collect();
        let r = refine([5.2, 4.9], &points, &radii);
        assert!((r.point[0] - 5.0).abs() < 1e-8 && (r.point[1] - 5.0).abs() < 1e-8);
        assert!(r.covariance[0][0].abs() < 1e-12);
    }

    #[test]
    fn too_few_or_degenerate_inliers_leave_the_point() {
        let r = refine([1.0, 2.0], &[[0.0, 0.0], [1.0, 0.0]], &[1.0, 1.0]);
        assert_eq!(r.point, [1.0, 2.0]);
        assert!(r.covariance[0][0].is_infinite());
        // Voters on the x axis, keypoint on the axis: y is unconstrained to first order.
        let points = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]];
        let radii = [10.0, 9.0, 8.0, 7.0];
        let r = refine([10.0, 0.0], &points, &radii);
        assert!(r.covariance[1][1].is_infinite());
    }
}
