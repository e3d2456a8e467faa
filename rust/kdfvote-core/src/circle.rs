//! Circle-circle intersection and the third-circle choice between its two solutions.

use crate::Point;

/// Centres closer than this (pixels) are treated as coincident: their circles define no point.
pub const COINCIDENT_EPS: f64 = 1e-9;

/// What two circles have in common.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Intersection {
    /// Two intersection points (equal when the circles are tangent).
    Two(Point, Point),
    /// The circles do not meet (separate or nested): the compromise point on the line of centres,
    /// midway between the two circles' nearest boundary points. It is continuous with the tangent
    /// intersection, so small noise that pulls tangent circles apart moves the point only a little.
    Compromise(Point),
    /// Coincident centres: every or no point lies on both circles, none is a hypothesis.
    Coincident,
}

/// Intersect the circle (c1, r1) with the circle (c2, r2).
pub fn intersect(c1: Point, r1: f64, c2: Point, r2: f64) -> Intersection {
    let dx = c2[0] - c1[0];
    let dy = c2[1] - c1[1];
    let d = (dx * dx + dy * dy).sqrt();
    if d < COINCIDENT_EPS {
        return Intersection::Coincident;
    }
    let (ux, uy) = (dx / d, dy / d);
    // Signed distance from c1, along the line of centres, to the chord through both intersections.
    let a = (d * d + r1 * r1 - r2 * r2) / (2.0 * d);
    let h2 = r1 * r1 - a * a;
    if h2 >= 0.0 {
        let h = h2.sqrt();
        let bx = c1[0] + a * ux;
        let by = c1[1] + a * uy;
        // Perpendicular (-uy, ux): the first solution is to the left of c1 -> c2.
        return Intersection::Two([bx - h * uy, by + h * ux], [bx + h * uy, by - h * ux]);
    }
    let t = if d > r1 + r2 {
        // Separate: midway across the gap between the circles.
        0.5 * (d + r1 - r2)
    } else if r1 >= r2 {
        // Circle 2 inside circle 1: between the boundaries on the far side of c2.
        0.5 * (d + r1 + r2)
    } else {
        // Circle 1 inside circle 2: between the boundaries on the far side of c1.
        0.5 * (d - r1 - r2)
    };
    Intersection::Compromise([c1[0] + t * ux, c1[1] + t * uy])
}

/// |‖h − c‖ − r|: how far h lies from the circle (c, r).
#[inline]
pub fn circle_residual(h: Point, c: Point, r: f64) -> f64 {
    let dx = h[0] - c[0];
    let dy = h[1] - c[1];
    ((dx * dx + dy * dy).sqrt() - r).abs()
}

/// The hypothesis of the pair (c1, r1), (c2, r2) judged by the third circle (c3, r3): of two
/// intersections, the one closer to the third circle (the first on a tie); `None` when the centres
/// coincide.
pub fn pair_hypothesis(
    c1: Point,
    r1: f64,
    c2: Point,
    r2: f64,
    c3: Point,
    r3: f64,
) -> Option<Point> {
    match intersect(c1, r1, c2, r2) {
        Intersection::Two(a, b) => {
            if circle_residual(b, c3, r3) < circle_residual(a, c3, r3) {
                Some(b)
            } else {
                Some(a)
            }
        }
        Intersection::Compromise(p) => Some(p),
        Intersection::Coincident => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Point, b: Point, tol: f64) -> bool {
        (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol
    }

    #[test]
    fn two_points_are_on_both_circles() {
        let (c1, r1, c2, r2) = ([0.0, 0.0], 5.0, [8.0, 0.0], 5.0);
        match intersect(c1, r1, c2, r2) {
            Intersection::Two(a, b) => {
                assert!(close(a, [4.0, 3.0], 1e-12), "{a:?}");
                assert!(close(b, [4.0, -3.0], 1e-12), "{b:?}");
            }
            other => panic!("expected two points, got {other:?}"),
        }
    }

    #[test]
    fn tangent_circles_meet_once() {
        // External tangency.
        match intersect([0.0, 0.0], 3.0, [5.0, 0.0], 2.0) {
            Intersection::Two(a, b) => {
                assert!(close(a, [3.0, 0.0], 1e-9) && close(b, [3.0, 0.0], 1e-9));
            }
            other => panic!("{other:?}"),
        }
        // Internal tangency: circle 2 inside circle 1 touching at (4, 0).
        match intersect([0.0, 0.0], 4.0, [1.0, 0.0], 3.0) {
            Intersection::Two(a, b) => {
                assert!(close(a, [4.0, 0.0], 1e-9) && close(b, [4.0, 0.0], 1e-9));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn separate_circles_give_gap_midpoint() {
        // Gap between x = 2 and x = 7: midpoint 4.5.
        assert_eq!(
            intersect([0.0, 0.0], 2.0, [10.0, 0.0], 3.0),
            Intersection::Compromise([4.5, 0.0])
        );
    }

    #[test]
    fn nested_circles_give_midpoint_on_far_side() {
        // Circle 2 (centre 1, r 1) inside circle 1 (r 5): boundaries at x = 5 and x = 2 -> 3.5.
        assert_eq!(
            intersect([0.0, 0.0], 5.0, [1.0, 0.0], 1.0),
            Intersection::Compromise([3.5, 0.0])
        );
        // Circle 1 inside circle 2: boundaries at x = -1 and x = -4 -> -2.5.
        assert_eq!(
            intersect([0.0, 0.0], 1.0, [1.0, 0.0], 5.0),
            Intersection::Compromise([-2.5, 0.0])
        );
    }

    #[test]
    fn compromise_is_continuous_with_tangency() {
        let Intersection::Compromise(p) = intersect([0.0, 0.0], 3.0, [5.0 + 1e-6, 0.0], 2.0) else {
            panic!()
        };
        assert!(close(p, [3.0, 0.0], 1e-6));
    }

    #[test]
    fn coincident_centres_give_nothing() {
        assert_eq!(
            intersect([1.0, 2.0], 3.0, [1.0, 2.0], 3.0),
            Intersection::Coincident
        );
        assert_eq!(
            pair_hypothesis([1.0, 2.0], 3.0, [1.0, 2.0], 4.0, [0.0, 0.0], 1.0),
            None
        );
    }

    #[test]
    fn third_circle_picks_the_right_intersection() {
        let k: Point = [4.0, 3.0];
        let c3: Point = [0.0, 6.0];
        let r3 = ((k[0] - c3[0]).powi(2) + (k[1] - c3[1]).powi(2)).sqrt();
        let h = pair_hypothesis([0.0, 0.0], 5.0, [8.0, 0.0], 5.0, c3, r3).unwrap();
        assert!(close(h, k, 1e-12));
        let h = pair_hypothesis([0.0, 0.0], 5.0, [8.0, 0.0], 5.0, [0.0, -6.0], r3).unwrap();
        assert!(close(h, [4.0, -3.0], 1e-12));
    }

    #[test]
    fn far_keypoint_is_recovered() {
        // A keypoint 5000 px away from two nearby voters.
        let k = [5000.0, -3000.0];
        let dist = |c: Point| ((k[0] - c[0]).powi(2) + (k[1] - c[1]).powi(2)).sqrt();
        let (c1, c2, c3) = ([10.0, 10.0], [50.0, 30.0], [20.0, 60.0]);
        let h = pair_hypothesis(c1, dist(c1), c2, dist(c2), c3, dist(c3)).unwrap();
        assert!(close(h, k, 1e-6), "{h:?}");
    }
}
