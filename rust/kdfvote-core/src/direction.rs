//! PVNet-style direction vote, the baseline KDFNet compares against (Sec. IV): every object pixel
//! predicts the unit vector towards the keypoint; pairs of voters give hypotheses where their lines
//! cross, and a voter supports h when its vector points at h within an angle.
//!
//! It shares the distance vote's voters (same stream, same mask handling) so the two can be
//! compared on the same pixels.

use crate::error::VoteError;
use crate::rng::{sample_without_replacement, Purpose, Stream};
use crate::vote::{first_invalid, object_pixels, FieldShape, KeypointVote, MAX_TRIPLETS};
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

fn inliers(h: Point, points: &[Point], dirs: &[Point], cos_threshold: f64) -> i64 {
    points
        .iter()
        .zip(dirs)
        .filter(|(p, v)| {
            let (wx, wy) = (h[0] - p[0], h[1] - p[1]);
            let n = (wx * wx + wy * wy).sqrt();
            n > 0.0 && wx * v[0] + wy * v[1] > cos_threshold * n
        })
        .count() as i64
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
    Ok((0..shape.batch * shape.keypoints)
        .into_par_iter()
        .map(|task| {
            let field = &directions[task * 2 * hw..(task + 1) * 2 * hw];
            let mut voters = object[task / shape.keypoints].clone();
            let stream = Stream::new(params.seed, task as u64, Purpose::Voters);
            sample_without_replacement(&mut voters, params.n_voters, &stream);
            let n = voters.len();
            if n < 2 {
                return KeypointVote {
                    keypoint: [f64::NAN; 2],
                    score: 0,
                    n_voters: n as i64,
                    covariance: None,
                };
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
            let hyps: Vec<Point> = (0..params.n_hypotheses as u64)
                .map(|i| {
                    let a = pairs.below(2 * i, n as u64) as usize;
                    let mut b = pairs.below(2 * i + 1, n as u64 - 1) as usize;
                    if b >= a {
                        b += 1;
                    }
                    line_intersection(points[a], dirs[a], points[b], dirs[b])
                        .unwrap_or([f64::NAN; 2])
                })
                .collect();
            let scores: Vec<i64> = hyps
                .par_iter()
                .map(|&h| inliers(h, &points, &dirs, params.cos_threshold))
                .collect();
            let (best, &score) =
                scores
                    .iter()
                    .enumerate()
                    .fold((0, &scores[0]), |acc, x| if x.1 > acc.1 { x } else { acc });
            KeypointVote {
                keypoint: hyps[best],
                score,
                n_voters: n as i64,
                covariance: None,
            }
        })
        .collect())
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
        };
        let r = direction_vote(&dirs, &mask, shape, &params).unwrap()[0];
        assert!((r.keypoint[0] - k[0]).abs() < 0.01 && (r.keypoint[1] - k[1]).abs() < 0.01);
        assert!(r.score > 450);
    }
}
