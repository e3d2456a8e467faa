//! Least-squares refinement of a winning hypothesis on its inliers:
//! minimise Σ (‖h − p‖ − D_p)² by Gauss-Newton, and report the 2×2 covariance of h.

use crate::Point;
use nalgebra::{Matrix2, Vector2};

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

#[cfg(test)]
mod tests {
    use super::*;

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
