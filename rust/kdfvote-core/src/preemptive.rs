//! Preemptive scoring (Nistér, "Preemptive RANSAC for live structure and motion estimation",
//! ICCV 2003): score every hypothesis on a short first block of voters and keep the best
//! quarter, then score the survivors on the next block and keep the better half, and so on; the
//! last 48 are scored on every voter and the usual rule (`winner.rs`) picks among them. About
//! M·B (M hypotheses, blocks of B voters) + 48·N voter tests instead of M·N.
//!
//! The schedule was chosen on 120 noisy scenes × 16 keypoints against the exhaustive vote
//! (docs/speed.md): Nistér's plain halving down to 8 was 1.7 and 3.3 points behind it within
//! 1 px at σ 1 px / 40 % outliers and σ 1.5 / 50 %; this one is within 0.4 points at both (32
//! finalists: 1.0 behind; 64: level, but slower), and cheaper, since the first block (all M
//! hypotheses) is half as long and the next has a quarter of them.
//!
//! Blocks are consecutive in the order [`stride_order`] gives, which spreads them over the object
//! even when the voters are every mask pixel in row-major order. Partial counts are exact (f64),
//! so `kdfvote.voting.reference` reproduces the schedule.

use crate::alloc::{try_vec, AllocError};
use crate::error::VoteError;
use crate::kernel::LANES;
use crate::voters::Voters;
use crate::winner::select_winner;
use crate::Point;

/// Hypotheses left when the halving stops; they are scored on every voter.
pub const FINAL_SURVIVORS: usize = 48;

/// The first block's survivors: 1 in this many (later blocks keep half).
pub const FIRST_KEEP_ONE_IN: usize = 4;

/// Voters per block: N / 32, at least 64 (so that a block's counts mean something), rounded up
/// to whole SIMD steps of the f32 kernel.
pub fn block_size(n: usize) -> usize {
    n.div_ceil(32).max(64).next_multiple_of(LANES)
}

/// Voters in the first block, which scores every hypothesis: half a block, rounded up to whole
/// SIMD steps.
pub fn first_block_size(n: usize) -> usize {
    (block_size(n) / 2).next_multiple_of(LANES)
}

fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// The visiting order of n voters: i -> (i · s) mod n with s ≈ 0.618 n coprime to n (a golden
/// stride), a permutation that scatters neighbours. Its n indices are reserved fallibly, like
/// the voters they order.
pub fn stride_order(n: usize) -> Result<Vec<usize>, AllocError> {
    let mut order = try_vec(n, "n_voters")?;
    if n == 0 {
        return Ok(order);
    }
    let mut s = (((n as u128) * 0x9E37_79B9_7F4A_7C15u128) >> 64) as usize;
    s = s.max(1);
    while gcd(s, n) != 1 {
        s += 1;
    }
    // i · s mod n by repeated addition (no 128-bit division): acc < n and s < n, so no overflow.
    let mut acc = 0usize;
    order.extend((0..n).map(|_| {
        let i = acc;
        acc += s;
        if acc >= n {
            acc -= n;
        }
        i
    }));
    Ok(order)
}

thread_local! {
    /// The last order this thread built: a vote's keypoints mostly have the same number of
    /// voters, so one order serves them all (it was 4 % of the preemptive vote).
    static LAST_ORDER: std::cell::RefCell<Vec<usize>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Orders up to this length are kept per thread (512 KB); longer ones are built each time.
const CACHED_ORDER_MAX: usize = 1 << 16;

/// `f` of [`stride_order`]`(n)`, built once per thread for consecutive calls with the same n.
/// An order that cannot be allocated is `f`'s error type's out-of-memory error.
pub fn with_stride_order<R, E: From<AllocError>>(
    n: usize,
    f: impl FnOnce(&[usize]) -> Result<R, E>,
) -> Result<R, E> {
    if n > CACHED_ORDER_MAX {
        return f(&stride_order(n)?);
    }
    LAST_ORDER.with(|cell| {
        let mut order = cell.borrow_mut();
        if order.len() != n {
            *order = stride_order(n)?;
        }
        f(&order)
    })
}

/// The survivors of the halving: hypothesis indices (ascending), their points and their partial
/// counts, kept side by side so each round reads them in order.
struct Survivors {
    index: Vec<u32>,
    point: Vec<Point>,
    partial: Vec<i64>,
}

impl Survivors {
    /// Keep the `keep` best by partial count, ties to the lower index, in place and still
    /// ascending: a histogram of the counts (small integers) finds the cutoff count in linear
    /// time, no sort or selection by key.
    fn keep_best(&mut self, keep: usize, histogram: &mut Vec<u32>) {
        if keep >= self.index.len() {
            return;
        }
        let top = self.partial.iter().copied().max().unwrap_or(0) as usize;
        histogram.clear();
        histogram.resize(top + 1, 0);
        for &p in &self.partial {
            histogram[p as usize] += 1;
        }
        // The cutoff: fewer than `keep` survivors count more than it, at least `keep` at least it.
        let (mut cutoff, mut above) = (top, 0usize);
        while above + (histogram[cutoff] as usize) < keep {
            above += histogram[cutoff] as usize;
            cutoff -= 1;
        }
        let mut at_cutoff = keep - above; // those counting exactly the cutoff: the lowest indices
                                          // Branch-free compaction: every entry is copied to `kept` (<= j) and only a survivor
                                          // advances it. Whether one stays is data-dependent, so a branch mispredicted half the
                                          // time; this loop was 12 % of the preemptive vote with it.
        let mut kept = 0;
        for j in 0..self.index.len() {
            let p = self.partial[j] as usize;
            let at = p == cutoff;
            let stays = (p > cutoff) | (at & (at_cutoff > 0));
            at_cutoff -= (at & stays) as usize;
            self.index[kept] = self.index[j];
            self.point[kept] = self.point[j];
            self.partial[kept] = self.partial[j];
            kept += stays as usize;
        }
        self.index.truncate(kept);
        self.point.truncate(kept);
        self.partial.truncate(kept);
    }
}

/// The winner among `hyps` under preemptive scoring: (index, exact inlier count on all voters).
/// `points` and `radii` must already be in [`stride_order`].
pub fn preemptive_winner(
    hyps: &[Point],
    points: &[Point],
    radii: &[f64],
    threshold: f64,
) -> Result<(usize, i64), VoteError> {
    let n = points.len();
    let block = block_size(n);
    // One layout, loose and tight, for every block and the final round: a block is a range of it.
    let voters = Voters::new(points, radii, threshold)?;
    let tight = voters.tight_layout()?;
    let mut s = Survivors {
        index: try_vec(hyps.len(), "n_triplets")?,
        point: try_vec(hyps.len(), "n_triplets")?,
        partial: try_vec(hyps.len(), "n_triplets")?,
    };
    s.index.extend(0..hyps.len() as u32);
    s.point.extend_from_slice(hyps);
    s.partial.resize(hyps.len(), 0);
    let mut counts: Vec<i64> = try_vec(hyps.len(), "n_triplets")?;
    let mut histogram: Vec<u32> = Vec::new();
    let (mut start, mut first) = (0, true);
    while s.index.len() > FINAL_SURVIVORS && start < n {
        let end = (start + if first { first_block_size(n) } else { block }).min(n);
        // Exact counts (f64 where the kernel's loose and tight counts disagree), so the schedule
        // is the reference's.
        counts.clear();
        counts.resize(s.point.len(), 0);
        voters.range_scores(tight.as_ref(), start..end, &s.point, &mut counts);
        for (p, &c) in s.partial.iter_mut().zip(&counts) {
            *p += c;
        }
        let one_in = if first { FIRST_KEEP_ONE_IN } else { 2 };
        let keep = s.index.len().div_ceil(one_in).max(FINAL_SURVIVORS);
        s.keep_best(keep, &mut histogram);
        (start, first) = (end, false);
    }
    // The last few on every voter, exact where it matters, and the usual rule.
    let counts = voters.contender_counts(tight.as_ref(), &s.point);
    let (j, count) = select_winner(&s.point, &counts, &voters)?;
    Ok((s.index[j] as usize, count))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stride_order_is_a_permutation() {
        for n in [1usize, 2, 3, 4, 10, 64, 97, 4096, 15276] {
            let mut o = stride_order(n).unwrap();
            assert_eq!(o.len(), n);
            o.sort_unstable();
            assert!(o.iter().enumerate().all(|(i, &j)| i == j), "n = {n}");
        }
        // Neighbours in the order are far apart in the input.
        let o = stride_order(1000).unwrap();
        assert!(o.windows(2).all(|w| w[0].abs_diff(w[1]) > 100));
    }

    #[test]
    fn the_cached_order_is_the_order() {
        for n in [
            5usize,
            5,
            97,
            5,
            CACHED_ORDER_MAX,
            CACHED_ORDER_MAX + 3,
            4096,
        ] {
            let cached = with_stride_order(n, |o| Ok::<_, AllocError>(o.to_vec()));
            assert_eq!(cached, stride_order(n), "n = {n}");
        }
    }

    #[test]
    fn finds_the_keypoint_among_bad_hypotheses() {
        let k = [20.0, 30.0];
        let points: Vec<Point> = (0..2000)
            .map(|i| [(i % 50) as f64, (i / 50) as f64])
            .collect();
        let radii: Vec<f64> = points
            .iter()
            .map(|p| ((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt())
            .collect();
        let order = stride_order(points.len()).unwrap();
        let p: Vec<Point> = order.iter().map(|&i| points[i]).collect();
        let r: Vec<f64> = order.iter().map(|&i| radii[i]).collect();
        let v = Voters::new(&p, &r, 0.4).unwrap();
        let mut hyps: Vec<Point> = (0..300)
            .map(|j| [j as f64 * 0.37, 60.0 - j as f64 * 0.2])
            .collect();
        hyps[211] = [20.01, 29.99];
        let (best, count) = preemptive_winner(&hyps, &p, &r, 0.4).unwrap();
        assert_eq!(best, 211);
        assert_eq!(count, v.count_inliers(hyps[211]));
    }
}
