//! The distance vote for whole fields: voters from the mask, triplets, hypotheses, scores, argmax,
//! optional refinement; parallel over batch × keypoints (and hypotheses inside each).

use crate::alloc::try_vec;
use crate::error::VoteError;
use crate::hypotheses::extend_hypotheses;
use crate::input::{
    check_threshold, first_invalid, invalid_distance, object_pixel_lists, FieldShape, KeypointVote,
    MAX_TRIPLETS,
};
use crate::preemptive::{preemptive_winner, with_stride_order};
use crate::refine::{refine_log, refine_winner, Refinement};
use crate::rng::{sample_without_replacement, triplets, Purpose, Stream};
use crate::voters::Voters;
use crate::winner::select_winner;
use crate::Point;
use rayon::prelude::*;

/// How hypotheses are scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Strategy {
    /// Every hypothesis against every voter (the paper's vote).
    #[default]
    Exhaustive,
    /// Nistér's preemptive scoring: blocks of voters, the better half survives each (`preemptive.rs`).
    Preemptive,
}

impl Strategy {
    /// The strategy named `name` ("exhaustive" or "preemptive").
    pub fn parse(name: &str) -> Result<Self, VoteError> {
        match name {
            "exhaustive" => Ok(Strategy::Exhaustive),
            "preemptive" => Ok(Strategy::Preemptive),
            other => Err(VoteError::Parameter {
                arg: "strategy",
                expected: "'exhaustive' or 'preemptive'",
                got: format!("{other:?}"),
            }),
        }
    }
}

/// The vote's settings; see `kdfvote.vote` for their meaning.
#[derive(Debug, Clone, PartialEq)]
pub struct VoteParams {
    pub n_voters: usize,
    pub n_triplets: usize,
    pub threshold: f64,
    pub max_distance: Option<f64>,
    pub refine: Refinement,
    pub seed: u64,
    pub strategy: Strategy,
}

impl Default for VoteParams {
    fn default() -> Self {
        VoteParams {
            n_voters: 4096,
            n_triplets: 1024,
            threshold: 0.4,
            max_distance: None,
            refine: Refinement::Off,
            seed: 0,
            strategy: Strategy::Exhaustive,
        }
    }
}

/// Bytes one keypoint's vote holds at its peak per triplet: three f64 hypotheses (48), their
/// loose counts (12) and candidate indices (12).
pub const BYTES_PER_TRIPLET: usize = 72;

impl VoteParams {
    pub fn validate(&self) -> Result<(), VoteError> {
        if self.n_voters < 3 {
            return Err(VoteError::Parameter {
                arg: "n_voters",
                expected: "an integer >= 3",
                got: self.n_voters.to_string(),
            });
        }
        if self.n_triplets < 1 || self.n_triplets > MAX_TRIPLETS {
            return Err(VoteError::Parameter {
                arg: "n_triplets",
                expected: "an integer in [1, 2^24]",
                got: self.n_triplets.to_string(),
            });
        }
        check_threshold(self.threshold)?;
        if let Some(m) = self.max_distance {
            if m.is_nan() || m <= 0.0 {
                return Err(VoteError::Parameter {
                    arg: "max_distance",
                    expected: "None or a number > 0",
                    got: m.to_string(),
                });
            }
        }
        Ok(())
    }
}

/// Vote every field of `kdf` (B, K, H, W, row-major) over `mask` (B, H, W, nonzero = object).
/// Returns B × K results in (b, k) order. Runs on the current rayon pool.
pub fn vote(
    kdf: &[f32],
    mask: &[u8],
    shape: FieldShape,
    params: &VoteParams,
) -> Result<Vec<KeypointVote>, VoteError> {
    params.validate()?;
    let hw = shape.pixels();
    let expected = shape.batch * shape.keypoints * hw;
    if kdf.len() != expected {
        return Err(VoteError::Shape {
            arg: "kdf",
            expected: format!("{expected} values for {shape:?}"),
            got: kdf.len().to_string(),
        });
    }
    if mask.len() != shape.batch * hw {
        return Err(VoteError::Shape {
            arg: "mask",
            expected: format!("{} values for {shape:?}", shape.batch * hw),
            got: mask.len().to_string(),
        });
    }
    // Each task checks its own field before voting on it: one parallel pass instead of a
    // whole-input scan first (memory-bound, so it hardly ran faster on 2 threads than on 1),
    // and the field is then in cache for the vote. The errors keep their precedence: the first
    // bad distance in (b, k, y, x) order, then an empty mask.
    let object = object_pixel_lists(mask, shape);
    let results: Vec<Result<KeypointVote, VoteError>> = (0..shape.batch * shape.keypoints)
        .into_par_iter()
        .map(|task| {
            let b = task / shape.keypoints;
            let field = &kdf[task * hw..(task + 1) * hw];
            if let Some(i) = first_invalid(field, |v| (0.0..f32::INFINITY).contains(&v)) {
                return Err(invalid_distance(kdf, shape, task * hw + i));
            }
            vote_one(field, &object[b], shape.width, task as u64, params)
        })
        .collect();
    let bad_distance = results
        .iter()
        .find(|r| matches!(r, Err(VoteError::InvalidDistance { .. })));
    if let Some(Err(e)) = bad_distance {
        return Err(e.clone());
    }
    if let Some(b) = object.iter().position(|p| p.is_empty()) {
        return Err(VoteError::EmptyMask { batch_index: b });
    }
    results.into_iter().collect()
}

/// Division of pixel indices by the image width without a division instruction (one per voter
/// was 2 % of a vote): Lemire's quotient ((M · i) >> 64) with M = ⌊(2⁶⁴ − 1) / w⌋ + 1, exact
/// for every 32-bit i and w ("Faster remainder by direct computation", 2019).
struct RowDivisor {
    magic: u128, // 2⁶⁴ itself for w = 1, hence u128
}

impl RowDivisor {
    fn new(width: usize) -> Self {
        let w = u32::try_from(width).expect("pixel indices are u32, so the width is one");
        RowDivisor {
            magic: (u64::MAX / w.max(1) as u64) as u128 + 1,
        }
    }

    #[inline(always)]
    fn quotient(&self, i: u32) -> u32 {
        ((self.magic * i as u128) >> 64) as u32
    }
}

/// Vote one field: `object` lists the mask's pixels (row-major indices, ascending).
pub fn vote_one(
    field: &[f32],
    object: &[u32],
    width: usize,
    task: u64,
    params: &VoteParams,
) -> Result<KeypointVote, VoteError> {
    // Every buffer of the voters is reserved fallibly: a mask of many pixels per keypoint
    // (one such vote per task, in parallel) gets an error naming it, not an abort.
    let mut candidates: Vec<u32> = try_vec(object.len(), "mask")?;
    match params.max_distance {
        Some(m) => candidates.extend(
            object
                .iter()
                .copied()
                .filter(|&i| (field[i as usize] as f64) < m),
        ),
        None => candidates.extend_from_slice(object),
    }
    let voter_stream = Stream::new(params.seed, task, Purpose::Voters);
    sample_without_replacement(&mut candidates, params.n_voters, &voter_stream);
    let n = candidates.len();
    if n < 3 {
        return Ok(KeypointVote {
            keypoint: [f64::NAN, f64::NAN],
            score: 0,
            n_voters: n as i64,
            covariance: params.refine.is_on().then_some([[f64::NAN; 2]; 2]),
        });
    }
    let row = RowDivisor::new(width);
    let mut points: Vec<Point> = try_vec(n, "n_voters")?;
    points.extend(candidates.iter().map(|&i| {
        let y = row.quotient(i);
        [(i - y * width as u32) as f64, y as f64]
    }));
    let mut radii: Vec<f64> = try_vec(n, "n_voters")?;
    radii.extend(candidates.iter().map(|&i| field[i as usize] as f64));

    let triplet_stream = Stream::new(params.seed, task, Purpose::Triplets);
    let mut hyps: Vec<Point> = try_vec(3 * params.n_triplets, "n_triplets")?;
    extend_hypotheses(
        &points,
        &radii,
        triplets(n, params.n_triplets, &triplet_stream),
        &mut hyps,
    );
    let (best, score) = match params.strategy {
        Strategy::Exhaustive => {
            let voters = Voters::new(&points, &radii, params.threshold)?;
            let mut loose: Vec<u32> = try_vec(hyps.len(), "n_triplets")?;
            loose.resize(hyps.len(), 0);
            voters.loose_counts(&hyps, &mut loose);
            select_winner(&hyps, &loose, &voters)?
        }
        Strategy::Preemptive => {
            let (p, r) = with_stride_order(n, |order| -> Result<_, VoteError> {
                let mut p: Vec<Point> = try_vec(n, "n_voters")?;
                let mut r: Vec<f64> = try_vec(n, "n_voters")?;
                p.extend(order.iter().map(|&i| points[i]));
                r.extend(order.iter().map(|&i| radii[i]));
                Ok((p, r))
            })?;
            preemptive_winner(&hyps, &p, &r, params.threshold)?
        }
    };
    let winner = hyps[best];

    let refined = match params.refine {
        Refinement::Off => None,
        Refinement::Distance => Some(refine_winner(winner, &points, &radii, params.threshold)),
        Refinement::Log => Some(refine_log(winner, &points, &radii)),
    };
    let (keypoint, covariance) = match refined {
        Some(r) => (r.point, Some(r.covariance)),
        None => (winner, None),
    };
    Ok(KeypointVote {
        keypoint,
        score,
        n_voters: n as i64,
        covariance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An exact field for keypoint k over an h × w image.
    fn field(k: Point, h: usize, w: usize) -> Vec<f32> {
        (0..h * w)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                ((x - k[0]).powi(2) + (y - k[1]).powi(2)).sqrt() as f32
            })
            .collect()
    }

    fn disc_mask(h: usize, w: usize, c: Point, r: f64) -> Vec<u8> {
        (0..h * w)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                ((x - c[0]).powi(2) + (y - c[1]).powi(2) < r * r) as u8
            })
            .collect()
    }

    fn shape(b: usize, k: usize, h: usize, w: usize) -> FieldShape {
        FieldShape {
            batch: b,
            keypoints: k,
            height: h,
            width: w,
        }
    }

    #[test]
    fn exact_fields_inside_and_outside_the_image() {
        let (h, w) = (64, 80);
        let kps = [[30.25, 20.5], [-40.0, 100.0], [300.0, -250.0], [79.0, 63.0]];
        let kdf: Vec<f32> = kps.iter().flat_map(|&k| field(k, h, w)).collect();
        let mask = disc_mask(h, w, [40.0, 32.0], 20.0);
        let res = vote(
            &kdf,
            &mask,
            shape(1, kps.len(), h, w),
            &VoteParams::default(),
        )
        .unwrap();
        for (r, k) in res.iter().zip(kps) {
            let err = ((r.keypoint[0] - k[0]).powi(2) + (r.keypoint[1] - k[1]).powi(2)).sqrt();
            assert!(err < 0.01, "keypoint {k:?}: got {:?}", r.keypoint);
            assert_eq!(r.n_voters, mask.iter().filter(|&&m| m != 0).count() as i64);
        }
    }

    #[test]
    fn same_result_for_any_thread_count() {
        let (h, w) = (48, 48);
        let kdf: Vec<f32> = field([20.0, 24.0], h, w)
            .into_iter()
            .enumerate()
            .map(|(i, d)| d + ((i * 2654435761) % 97) as f32 / 97.0)
            .collect();
        let mask = disc_mask(h, w, [24.0, 24.0], 15.0);
        let params = VoteParams {
            n_voters: 200,
            n_triplets: 300,
            refine: Refinement::Distance,
            ..Default::default()
        };
        let run = |t| {
            crate::parallel::pool(Some(t))
                .unwrap()
                .install(|| vote(&kdf, &mask, shape(1, 1, h, w), &params).unwrap())
        };
        assert_eq!(run(1), run(2));
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn max_distance_leaves_too_few_voters() {
        let (h, w) = (32, 32);
        let kdf = field([500.0, 500.0], h, w);
        let mask = vec![1u8; h * w];
        let params = VoteParams {
            max_distance: Some(10.0),
            ..Default::default()
        };
        let r = vote(&kdf, &mask, shape(1, 1, h, w), &params).unwrap()[0];
        assert!(r.keypoint[0].is_nan() && r.score == 0 && r.n_voters == 0);
    }

    #[test]
    fn row_divisor_is_exact() {
        for w in [
            1usize,
            2,
            3,
            7,
            64,
            100,
            255,
            256,
            640,
            641,
            4097,
            65535,
            1 << 20,
        ] {
            let d = RowDivisor::new(w);
            let s = Stream::new(3, w as u64, Purpose::Voters);
            let edges = [0u32, 1, w as u32 - 1, w as u32, u32::MAX - 1, u32::MAX];
            let random = (0..2000).map(|c| s.below(c, u32::MAX as u64) as u32);
            for i in edges.into_iter().chain(random) {
                assert_eq!(d.quotient(i), i / w as u32, "{i} / {w}");
            }
        }
    }

    #[test]
    fn the_first_bad_distance_wins_over_later_ones_and_an_empty_mask() {
        let (h, w) = (8, 8);
        let mut kdf: Vec<f32> = (0..4).flat_map(|_| field([4.0, 4.0], h, w)).collect();
        let mut mask = vec![1u8; 2 * h * w];
        mask[h * w..].fill(0); // batch 1 is empty
        let s = shape(2, 2, h, w);
        let p = VoteParams::default();
        kdf[3 * h * w + 5] = -2.0; // (1, 1, 0, 5)
        kdf[h * w + 9] = f32::NAN; // (0, 1, 1, 1): first in (b, k, y, x) order
        match vote(&kdf, &mask, s, &p) {
            Err(VoteError::InvalidDistance { index, .. }) => assert_eq!(index, vec![0, 1, 1, 1]),
            other => panic!("{other:?}"),
        }
        kdf[h * w + 9] = 1.0;
        match vote(&kdf, &mask, s, &p) {
            Err(VoteError::InvalidDistance { index, .. }) => assert_eq!(index, vec![1, 1, 0, 5]),
            other => panic!("{other:?}"),
        }
        kdf[3 * h * w + 5] = 1.0;
        assert!(matches!(
            vote(&kdf, &mask, s, &p),
            Err(VoteError::EmptyMask { batch_index: 1 })
        ));
    }

    #[test]
    fn invalid_inputs_are_errors() {
        let (h, w) = (8, 8);
        let mut kdf = field([4.0, 4.0], h, w);
        let mask = vec![1u8; h * w];
        let s = shape(1, 1, h, w);
        let p = VoteParams::default();
        assert!(matches!(
            vote(&kdf, &vec![0u8; h * w], s, &p),
            Err(VoteError::EmptyMask { batch_index: 0 })
        ));
        assert!(matches!(
            vote(&kdf[1..], &mask, s, &p),
            Err(VoteError::Shape { arg: "kdf", .. })
        ));
        let bad = VoteParams {
            n_voters: 2,
            ..Default::default()
        };
        assert!(matches!(
            vote(&kdf, &mask, s, &bad),
            Err(VoteError::Parameter {
                arg: "n_voters",
                ..
            })
        ));
        let bad = VoteParams {
            n_triplets: 0,
            ..Default::default()
        };
        assert!(matches!(
            vote(&kdf, &mask, s, &bad),
            Err(VoteError::Parameter {
                arg: "n_triplets",
                ..
            })
        ));
        kdf[10] = f32::NAN;
        match vote(&kdf, &mask, s, &p) {
            Err(VoteError::InvalidDistance { index, .. }) => assert_eq!(index, vec![0, 0, 1, 2]),
            other => panic!("{other:?}"),
        }
        kdf[10] = -1.0;
        assert!(matches!(
            vote(&kdf, &mask, s, &p),
            Err(VoteError::InvalidDistance { .. })
        ));
    }
}
