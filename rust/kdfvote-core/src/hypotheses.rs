//! Triplets of voters -> three keypoint hypotheses each (KDFNet, Sec. III-B).

use crate::circle::pair_hypothesis;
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
    let mut out = Vec::with_capacity(3 * triplets.len());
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
        out.extend(triplet_hypotheses(points, radii, idx));
    }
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
