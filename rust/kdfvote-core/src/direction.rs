//! PVNet-style direction vote, the baseline KDFNet compares against (Sec. IV): every object pixel
//! predicts the unit vector towards the keypoint; pairs of voters give hypotheses where their lines
//! cross, and a voter supports h when its vector points at h within an angle.
//!
//! It shares the distance vote's voters (same stream, same mask handling) so the two can be
//! compared on the same pixels.

use crate::alloc::try_vec;
use crate::error::VoteError;
use crate::input::{first_invalid, object_pixels, FieldShape, KeypointVote, MAX_TRIPLETS};
use crate::rng::{sample_without_replacement, Purpose, Stream};
use crate::Point;
use rayon::prelude::*;

/// Settings of the direction vote.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectionParams {
    pub n_voters: usize,
    pub n_hypotheses: usize,
    /// A voter supports h when cos(angle between its vector and h − p) exceeds this.
    pub cos_threshold: f64,
    pub seed: u64,
    /// Refine the winner by least squares over its inlier lines and report a covariance.
    pub refine: bool,
}

/// Where the lines p1 + s·v1 and p2 + u·v2 cross; `None` when they are (nearly) parallel.
pub fn line_intersection(p1: Point, v1: Point, p2: Point, v2: Point) -> Option<Point> {
    let cross = v1[0] * v2[1] - v1[1] * v2[0];
    if cross.abs() < 1e-9 {
        return None;
    }
    let (dx, dy) = (p2[0] - p1[0], p2[1] - p1[1]);
    let s = (dx * v2[1] - dy * v2[0]) / cross;
    Some([p1[0] + s * v1[0], p1[1] + s * v1[1]])
}

/// Whether the voter (p, v) supports h, and its residual: h's distance to the voter's line.
#[inline]
fn support(h: Point, p: Point, v: Point, cos_threshold: f64) -> Option<f64> {
    let (wx, wy) = (h[0] - p[0], h[1] - p[1]);
    let n = (wx * wx + wy * wy).sqrt();
    if n > 0.0 && wx * v[0] + wy * v[1] > cos_threshold * n {
        Some(v[0] * wy - v[1] * wx)
    } else {
        None
    }
}

/// Inlier count and sum of squared residuals (px²) of hypothesis h; NaN h has no inliers.
fn score_hypothesis(h: Point, points: &[Point], dirs: &[Point], cos_threshold: f64) -> (i64, f64) {
    let (mut count, mut sse) = (0i64, 0.0f64);
    for (&p, &v) in points.iter().zip(dirs) {
        if let Some(r) = support(h, p, v, cos_threshold) {
            count += 1;
            sse += r * r;
        }
    }
    (count, sse)
}

/// The distance vote's rule: most inliers, then the least squared residual, then lowest index.
fn select_winner(scores: &[(i64, f64)]) -> usize {
    let mut best = 0;
    for (i, s) in scores.iter().enumerate().skip(1) {
        let b = scores[best];
        if s.0 > b.0 || (s.0 == b.0 && s.1 < b.1) {
            best = i;
        }
    }
    best
}

/// Least-squares point of the inlier lines of h: minimises Σ (n_i · (x − p_i))² with n_i ⊥ v_i.
/// Two rounds (inliers re-taken at the refined point). Returns the point and σ² (A)⁻¹, or None
/// when the lines are (nearly) parallel, as on a thin object, and the point is unconstrained.
fn refine_point(
    h: Point,
    points: &[Point],
    dirs: &[Point],
    cos_threshold: f64,
) -> Option<(Point, [[f64; 2]; 2])> {
    let mut x = h;
    let mut cov = None;
    for _ in 0..2 {
        // Lines of random (outlier) directions can fall inside the angular cone yet pass far
        // from x; least squares would follow them. Keep the inliers whose distance to x is
        // within 2.5 robust standard deviations (1.4826 x the median absolute residual).
        let mut res: Vec<f64> = points
            .iter()
            .zip(dirs)
            .filter_map(|(&p, &v)| support(x, p, v, cos_threshold).map(f64::abs))
            .collect();
        if res.len() < 3 {
            return None;
        }
        let mid = res.len() / 2;
        let median = *res.select_nth_unstable_by(mid, f64::total_cmp).1;
        let cap = (2.5 * 1.4826 * median).max(1e-9);
        let (mut a, mut b, mut m) = ([0.0f64; 3], [0.0f64; 2], 0usize);
        for (&p, &v) in points.iter().zip(dirs) {
            match support(x, p, v, cos_threshold) {
                Some(r) if r.abs() <= cap => {}
                _ => continue,
            }
            let n = [-v[1], v[0]];
            let np = n[0] * p[0] + n[1] * p[1];
            a[0] += n[0] * n[0];
            a[1] += n[0] * n[1];
            a[2] += n[1] * n[1];
            b[0] += n[0] * np;
            b[1] += n[1] * np;
            m += 1;
        }
        let det = a[0] * a[2] - a[1] * a[1];
        let trace = a[0] + a[2];
        // det / trace² ≈ λmin / λmax: below 1e-4 the lines are too close to parallel for least
        // squares to place the point along them (a thin object)
        if m < 3 || det.is_nan() || det <= 1e-4 * trace * trace {
            return None;
        }
        let inv = [[a[2] / det, -a[1] / det], [-a[1] / det, a[0] / det]];
        let moved = [
            inv[0][0] * b[0] + inv[0][1] * b[1],
            inv[1][0] * b[0] + inv[1][1] * b[1],
        ];
        // least squares ignores that a voter only supports points ahead of it; a move that loses
        // support is not an improvement
        let before = score_hypothesis(x, points, dirs, cos_threshold).0;
        if score_hypothesis(moved, points, dirs, cos_threshold).0 >= before {
            x = moved;
        }
        let sse: f64 = points
            .iter()
            .zip(dirs)
            .filter_map(|(&p, &v)| support(x, p, v, cos_threshold))
            .filter(|r| r.abs() <= cap)
            .map(|r| r * r)
            .sum();
        let s2 = sse / (m as f64 - 2.0).max(1.0);
        cov = Some([
            [s2 * inv[0][0], s2 * inv[0][1]],
            [s2 * inv[1][0], s2 * inv[1][1]],
        ]);
    }
    cov.map(|c| (x, c))
}

/// Vote (B, K, 2, H, W) direction fields (x then y component) over (B, H, W) masks.
pub fn direction_vote(
    directions: &[f32],
    mask: &[u8],
    shape: FieldShape,
    params: &DirectionParams,
) -> Result<Vec<KeypointVote>, VoteError> {
    if params.n_voters < 2 {
        return Err(VoteError::Parameter {
            arg: "n_voters",
            expected: "an integer >= 2",
            got: params.n_voters.to_string(),
        });
    }
    if params.n_hypotheses < 1 || params.n_hypotheses > MAX_TRIPLETS {
        return Err(VoteError::Parameter {
            arg: "n_hypotheses",
            expected: "an integer in [1, 2^24]",
            got: params.n_hypotheses.to_string(),
        });
    }
    if !(params.cos_threshold > -1.0 && params.cos_threshold < 1.0) {
        return Err(VoteError::Parameter {
            arg: "cos_threshold",
            expected: "a number in (-1, 1)",
            got: params.cos_threshold.to_string(),
        });
    }
    let hw = shape.height * shape.width;
    if directions.len() != shape.batch * shape.keypoints * 2 * hw {
        return Err(VoteError::Shape {
            arg: "directions",
            expected: format!(
                "{} values for {shape:?} x 2",
                shape.batch * shape.keypoints * 2 * hw
            ),
            got: directions.len().to_string(),
        });
    }
    if mask.len() != shape.batch * hw {
        return Err(VoteError::Shape {
            arg: "mask",
            expected: format!("{} values", shape.batch * hw),
            got: mask.len().to_string(),
        });
    }
    if let Some(i) = first_invalid(directions, f32::is_finite) {
        return Err(VoteError::Parameter {
            arg: "directions",
            expected: "finite values",
            got: format!("{} at flat index {i}", directions[i]),
        });
    }
    let object = object_pixels(mask, shape)?;
    (0..shape.batch * shape.keypoints)
        .into_par_iter()
        .map(|task| -> Result<KeypointVote, VoteError> {
            let field = &directions[task * 2 * hw..(task + 1) * 2 * hw];
            let mut voters = object[task / shape.keypoints].clone();
            let stream = Stream::new(params.seed, task as u64, Purpose::Voters);
            sample_without_replacement(&mut voters, params.n_voters, &stream);
            let n = voters.len();
            if n < 2 {
                return Ok(KeypointVote {
                    keypoint: [f64::NAN; 2],
                    score: 0,
                    n_voters: n as i64,
                    covariance: params.refine.then_some([[f64::NAN; 2]; 2]),
                });
            }
            let w = shape.width;
            let points: Vec<Point> = voters
                .iter()
                .map(|&i| [(i as usize % w) as f64, (i as usize / w) as f64])
                .collect();
            let dirs: Vec<Point> = voters
                .iter()
                .map(|&i| {
                    let (x, y) = (field[i as usize] as f64, field[hw + i as usize] as f64);
                    let l = (x * x + y * y).sqrt().max(1e-12);
                    [x / l, y / l]
                })
                .collect();
            let pairs = Stream::new(params.seed, task as u64, Purpose::Pairs);
            // n_hypotheses sizes these two: fallible, a MemoryError rather than an abort
            let mut hyps: Vec<Point> = try_vec(params.n_hypotheses, "n_hypotheses")?;
            hyps.extend((0..params.n_hypotheses as u64).map(|i| {
                let a = pairs.below(2 * i, n as u64) as usize;
                let mut b = pairs.below(2 * i + 1, n as u64 - 1) as usize;
                if b >= a {
                    b += 1;
                }
                line_intersection(points[a], dirs[a], points[b], dirs[b]).unwrap_or([f64::NAN; 2])
            }));
            let mut scores: Vec<(i64, f64)> = try_vec(hyps.len(), "n_hypotheses")?;
            hyps.par_iter()
                .map(|&h| score_hypothesis(h, &points, &dirs, params.cos_threshold))
                .collect_into_vec(&mut scores);
            let best = select_winner(&scores);
            let (mut keypoint, mut covariance) = (hyps[best], None);
            if params.refine && scores[best].0 > 0 {
                match refine_point(keypoint, &points, &dirs, params.cos_threshold) {
                    Some((x, c)) => {
                        keypoint = x;
                        covariance = Some(c);
                    }
                    // unconstrained along the lines: keep the winner, mark the covariance unusable
                    None => covariance = Some([[f64::NAN; 2]; 2]),
                }
            } else if params.refine {
                covariance = Some([[f64::NAN; 2]; 2]);
            }
            Ok(KeypointVote {
                keypoint,
                score: scores[best].0,
                n_voters: n as i64,
                covariance,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_cross_where_expected() {
        let h = line_intersection([0.0, 0.0], [1.0, 0.0], [5.0, -3.0], [0.0, 1.0]).unwrap();
        assert_eq!(h, [5.0, 0.0]);
        assert!(line_intersection([0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]).is_none());
    }

    #[test]
    fn exact_directions_find_the_keypoint() {
        let (h, w) = (40usize, 50usize);
        let k = [31.5, 12.25];
        let mut dirs = vec![0f32; 2 * h * w];
        for i in 0..h * w {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let (dx, dy) = (k[0] - x, k[1] - y);
            let l = (dx * dx + dy * dy).sqrt();
            dirs[i] = (dx / l) as f32;
            dirs[h * w + i] = (dy / l) as f32;
        }
        let mask = vec![1u8; h * w];
        let shape = FieldShape {
            batch: 1,
            keypoints: 1,
            height: h,
            width: w,
        };
        let params = DirectionParams {
            n_voters: 500,
            n_hypotheses: 200,
            cos_threshold: 0.99,
            seed: 0,
            refine: false,
        };
        let r = direction_vote(&dirs, &mask, shape, &params).unwrap()[0];
        assert!((r.keypoint[0] - k[0]).abs() < 0.01 && (r.keypoint[1] - k[1]).abs() < 0.01);
        assert!(r.score > 450);
        let refined = direction_vote(
            &dirs,
            &mask,
            shape,
            &DirectionParams {
                refine: true,
                ..params
            },
        )
        .unwrap()[0];
        assert!((refined.keypoint[0] - k[0]).abs() < 1e-4);
        assert!((refined.keypoint[1] - k[1]).abs() < 1e-4);
        let c = refined.covariance.unwrap();
        assert!(c[0][0].is_finite() && c[0][0] >= 0.0);
    }

    #[test]
    fn ties_go_to_the_better_fit_then_the_lower_index() {
        assert_eq!(select_winner(&[(3, 2.0), (5, 9.0), (5, 1.0), (5, 1.0)]), 2);
        assert_eq!(select_winner(&[(1, 0.0)]), 0);
    }

    #[test]
    fn parallel_lines_leave_the_point_unrefined() {
        // every voter on the x axis points along +x: the lines coincide, x is unconstrained
        let points: Vec<Point> = (0..20).map(|i| [i as f64, 0.0]).collect();
        let dirs = vec![[1.0, 0.0]; 20];
        assert!(refine_point([30.0, 0.0], &points, &dirs, 0.99).is_none());
    }
}
