//! The winner of a vote, decided exactly in f64 from the f32 kernel's loose counts.
//!
//! Rule: the most inliers; among equally many, the least Σ residual² over the inliers; then the
//! lowest index. The loose counts are upper bounds, so only hypotheses whose loose count reaches
//! the best exact count found so far can win; each is evaluated in f64 (count and residuals in
//! one vectorised pass) and dropped as soon as it provably loses: its count can no longer reach
//! the best's, or it can at most tie and its partial residual sum (which only grows) already
//! exceeds the best's. On exact fields, where thousands of hypotheses tie on every voter, most of
//! them are dropped after a few blocks of voters, so exact fields cost about what noisy ones do.
//!
//! Dropping is exact, so the winner is the same whatever order (or thread) evaluates the
//! candidates.

use crate::alloc::try_vec;
use crate::error::VoteError;
use crate::ties::contenders;
use crate::voters::{Voters, EXACT_BLOCK};
use crate::Point;
use rayon::prelude::*;

/// f64 lanes of the exact pass (one AVX-512 register).
const L: usize = 8;

/// Candidates each rayon task evaluates in sequence (it keeps its own best to drop against).
const CANDIDATES_PER_TASK: usize = 32;

/// A fully evaluated hypothesis: exact count, Σ residual², index.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Eval {
    count: i64,
    fit: f64,
    index: usize,
}

impl Eval {
    fn beats(&self, other: &Eval) -> bool {
        self.count > other.count
            || (self.count == other.count
                && (self.fit < other.fit || (self.fit == other.fit && self.index < other.index)))
    }
}

impl Voters {
    /// Σ (‖h − p‖ − D_p)² over the inliers of h: how well its supporters fit it.
    pub fn inlier_sq_residuals(&self, h: Point) -> f64 {
        evaluate(self, h, u32::MAX, None).map_or(0.0, |e| e.1)
    }
}

/// Exact (count, Σ residual² over inliers) of h; None as soon as it provably loses to `best`
/// (count, fit). `loose` is an upper bound on its count.
pub(crate) fn evaluate(
    v: &Voters,
    h: Point,
    loose: u32,
    best: Option<(i64, f64)>,
) -> Option<(i64, f64)> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: `evaluate_avx512` needs only AVX-512F, which the CPU has (checked just
            // above); its loads are bounds-checked by its own assert.
            return unsafe { evaluate_avx512(v, h, loose, best) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `evaluate_avx2` needs only AVX2, which the CPU has (checked just above).
            return unsafe { evaluate_avx2(v, h, loose, best) };
        }
    }
    evaluate_portable(v, h, loose, best)
}

/// [`evaluate_portable`] in AVX-512 registers: lane l holds what the portable loop's lane l
/// does, with the same operations in the same order (no fused multiply-add; square roots are
/// correctly rounded on both), so the results are the same bits. LLVM left the portable loop's
/// square roots scalar, and the finalists' fits took 10 % of a preemptive vote.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn evaluate_avx512(
    v: &Voters,
    h: Point,
    loose: u32,
    best: Option<(i64, f64)>,
) -> Option<(i64, f64)> {
    use std::arch::x86_64::*;
    let n = v.len();
    let columns @ [x, y, r, lo2, hi2] = v.columns();
    let padded = x.len();
    // What the unchecked loads below rely on (`Voters` keeps it; checked here once per call).
    assert!(
        padded.is_multiple_of(EXACT_BLOCK) && columns.iter().all(|c| c.len() == padded),
        "voters padded to whole blocks"
    );
    let (hx, hy) = (_mm512_set1_pd(h[0]), _mm512_set1_pd(h[1]));
    let one = _mm512_set1_epi64(1);
    let mut count = _mm512_setzero_si512();
    let mut sum = _mm512_setzero_pd();
    let lanes = |sum: __m512d| {
        let mut s = [0f64; L];
        // SAFETY: `s` is an array of L = 8 f64, one 512-bit vector: the store stays inside it.
        unsafe { _mm512_storeu_pd(s.as_mut_ptr(), sum) };
        s
    };
    let mut start = 0;
    while start < padded {
        let end = start + EXACT_BLOCK;
        let mut i = start;
        while i < end {
            // SAFETY: i + L <= end <= padded: i steps by L from a multiple of EXACT_BLOCK (a
            // multiple of L) to below end, and padded, the length of all five columns, is a
            // multiple of EXACT_BLOCK (both asserted above).
            let (x, y, r, lo, hi) = unsafe {
                (
                    _mm512_loadu_pd(x.as_ptr().add(i)),
                    _mm512_loadu_pd(y.as_ptr().add(i)),
                    _mm512_loadu_pd(r.as_ptr().add(i)),
                    _mm512_loadu_pd(lo2.as_ptr().add(i)),
                    _mm512_loadu_pd(hi2.as_ptr().add(i)),
                )
            };
            let dx = _mm512_sub_pd(hx, x);
            let dy = _mm512_sub_pd(hy, y);
            let d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
            let inlier = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(
                _mm512_cmp_pd_mask::<_CMP_GT_OQ>(d2, lo),
                d2,
                hi,
            );
            let res = _mm512_sub_pd(_mm512_sqrt_pd(d2), r);
            // The portable loop adds 0.0 for an outlier: the same as not adding (sums are >= 0).
            sum = _mm512_mask_add_pd(sum, inlier, sum, _mm512_mul_pd(res, res));
            count = _mm512_mask_add_epi64(count, inlier, count, one);
            i += L;
        }
        start = end;
        if let Some((best_count, best_fit)) = best {
            let so_far = _mm512_reduce_add_epi64(count);
            let reachable = (loose as i64).min(so_far + n.saturating_sub(start) as i64);
            if reachable < best_count || (reachable == best_count && reduce(&lanes(sum)) > best_fit)
            {
                return None;
            }
        }
    }
    Some((_mm512_reduce_add_epi64(count), reduce(&lanes(sum))))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn evaluate_avx2(v: &Voters, h: Point, loose: u32, best: Option<(i64, f64)>) -> Option<(i64, f64)> {
    evaluate_portable(v, h, loose, best)
}

/// Lane sums reduced in a fixed order (the same on every ISA). Rounded addition is monotone, so
/// the reduction of partial lane sums never exceeds that of the final ones.
#[inline(always)]
fn reduce(s: &[f64; L]) -> f64 {
    ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]))
}

/// No fused multiply-add (Rust never contracts), so every ISA gives the same bits.
#[inline(always)]
fn evaluate_portable(
    v: &Voters,
    h: Point,
    loose: u32,
    best: Option<(i64, f64)>,
) -> Option<(i64, f64)> {
    let n = v.len();
    let [x, y, r, lo2, hi2] = v.columns();
    let padded = x.len();
    debug_assert_eq!(padded % EXACT_BLOCK, 0);
    let (hx, hy) = (h[0], h[1]);
    let mut count = [0i64; L];
    let mut sum = [0f64; L];
    let mut start = 0;
    while start < padded {
        let end = start + EXACT_BLOCK;
        let (x, y) = (&x[start..end], &y[start..end]);
        let (r, lo, hi) = (&r[start..end], &lo2[start..end], &hi2[start..end]);
        for c in 0..EXACT_BLOCK / L {
            for l in 0..L {
                let i = c * L + l;
                let dx = hx - x[i];
                let dy = hy - y[i];
                let d2 = dx * dx + dy * dy;
                let inlier = (d2 > lo[i]) & (d2 < hi[i]);
                let res = d2.sqrt() - r[i];
                sum[l] += if inlier { res * res } else { 0.0 };
                count[l] += inlier as i64;
            }
        }
        start = end;
        if let Some((best_count, best_fit)) = best {
            let so_far: i64 = count.iter().sum();
            let reachable = (loose as i64).min(so_far + n.saturating_sub(start) as i64);
            if reachable < best_count || (reachable == best_count && reduce(&sum) > best_fit) {
                return None;
            }
        }
    }
    Some((count.iter().sum(), reduce(&sum)))
}

/// The winner among `hyps` given their loose counts: (index, exact inlier count).
pub fn select_winner(
    hyps: &[Point],
    loose: &[u32],
    voters: &Voters,
) -> Result<(usize, i64), VoteError> {
    assert_eq!(hyps.len(), loose.len());
    let top = *loose.iter().max().expect("at least one hypothesis");
    if top == 0 {
        return Ok((0, 0)); // every count is 0: the lowest index wins
    }
    if top as usize == voters.len() {
        if let Some(c) = contenders(hyps, loose, voters)? {
            return Ok(race(&c, hyps, loose, voters));
        }
    }
    let wanted = loose.iter().filter(|&&c| c > 0).count();
    let mut candidates: Vec<u32> = try_vec(wanted, "n_triplets")?;
    candidates.extend((0..hyps.len() as u32).filter(|&i| loose[i as usize] > 0));
    // Highest loose counts first: they are the likeliest winners, and a sorted chunk can stop
    // at the first candidate that cannot reach its best.
    candidates.sort_unstable_by_key(|&i| (std::cmp::Reverse(loose[i as usize]), i));
    Ok(race(&candidates, hyps, loose, voters))
}

/// The best of `candidates` (non-empty, likeliest first): the first is scored fully, the rest in
/// parallel chunks, each dropping what provably loses to its best so far.
fn race(candidates: &[u32], hyps: &[Point], loose: &[u32], voters: &Voters) -> (usize, i64) {
    let first = candidates[0] as usize;
    let (count, fit) = evaluate(voters, hyps[first], loose[first], None).expect("no bound");
    let seed = Eval {
        count,
        fit,
        index: first,
    };
    let best = candidates[1..]
        .par_chunks(CANDIDATES_PER_TASK)
        .map(|chunk| {
            let mut best = seed;
            for &i in chunk {
                let i = i as usize;
                if (loose[i] as i64) < best.count {
                    continue;
                }
                if let Some((count, fit)) =
                    evaluate(voters, hyps[i], loose[i], Some((best.count, best.fit)))
                {
                    let e = Eval {
                        count,
                        fit,
                        index: i,
                    };
                    if e.beats(&best) {
                        best = e;
                    }
                }
            }
            best
        })
        .reduce(|| seed, |a, b| if b.beats(&a) { b } else { a });
    (best.index, best.count)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rule written out: exact counts, then Σ residual² summed plainly, then the index.
    fn brute_force(hyps: &[Point], points: &[Point], radii: &[f64], t: f64) -> (usize, i64) {
        let v = Voters::new(points, radii, t).unwrap();
        let counts: Vec<i64> = hyps.iter().map(|&h| v.count_inliers(h)).collect();
        let top = *counts.iter().max().unwrap();
        let mut best: Option<(usize, f64)> = None;
        for (i, &c) in counts.iter().enumerate() {
            if c != top {
                continue;
            }
            let fit = evaluate(&v, hyps[i], u32::MAX, None).unwrap().1;
            if best.is_none_or(|(_, f)| fit < f) {
                best = Some((i, fit));
            }
        }
        (best.unwrap().0, top)
    }

    fn exact_circles(k: Point, n: usize) -> (Vec<Point>, Vec<f64>) {
        let points: Vec<Point> = (0..n).map(|i| [(i % 23) as f64, (i / 23) as f64]).collect();
        let radii = points
            .iter()
            .map(|p| (((p[0] - k[0]).powi(2) + (p[1] - k[1]).powi(2)).sqrt() as f32) as f64)
            .collect();
        (points, radii)
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_avx512_fit_is_the_portable_one_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx512f") {
            return;
        }
        let k = [17.25, 9.5];
        let (points, mut radii) = exact_circles(k, 333); // not a multiple of 64: padding
        for (i, r) in radii.iter_mut().enumerate() {
            *r += ((i * 2654435761) % 1000) as f64 / 1000.0 - 0.5; // noise, some outliers
        }
        let v = Voters::new(&points, &radii, 0.4).unwrap();
        for j in 0..200 {
            let h = [
                k[0] + 0.37 * (j % 13) as f64 - 2.0,
                k[1] - 0.29 * (j % 7) as f64 + 1.0,
            ];
            let full = evaluate_portable(&v, h, u32::MAX, None).unwrap();
            // SAFETY: `evaluate_avx512` needs only AVX-512F, which the CPU has (checked above).
            let fast = unsafe { evaluate_avx512(&v, h, u32::MAX, None) }.unwrap();
            assert_eq!(full.0, fast.0);
            assert_eq!(full.1.to_bits(), fast.1.to_bits(), "hypothesis {h:?}");
            // The early drop decides alike, at the bound and either side of it.
            for best in [
                (full.0, full.1),
                (full.0, full.1 * 0.999),
                (full.0 + 1, 0.0),
                (full.0 - 1, 1e9),
            ] {
                for loose in [full.0 as u32, u32::MAX] {
                    let a = evaluate_portable(&v, h, loose, Some(best));
                    // SAFETY: as above.
                    let b = unsafe { evaluate_avx512(&v, h, loose, Some(best)) };
                    assert_eq!(
                        a.map(|e| (e.0, e.1.to_bits())),
                        b.map(|e| (e.0, e.1.to_bits()))
                    );
                }
            }
        }
    }

    #[test]
    fn many_ties_pick_the_best_fit_like_brute_force() {
        // Exact circles: every hypothesis near the keypoint supports all voters.
        let k = [11.3, 40.7];
        let (points, radii) = exact_circles(k, 300);
        let hyps: Vec<Point> = (0..500)
            .map(|j| {
                let a = j as f64 * 2.399;
                let r = 1e-3 * ((j * 7919) % 101) as f64 / 101.0;
                [k[0] + r * a.cos(), k[1] + r * a.sin()]
            })
            .collect();
        let v = Voters::new(&points, &radii, 0.4).unwrap();
        let mut loose = vec![0; hyps.len()];
        v.loose_counts(&hyps, &mut loose);
        let got = select_winner(&hyps, &loose, &v).unwrap();
        assert_eq!(got, brute_force(&hyps, &points, &radii, 0.4));
        assert_eq!(got.1, 300);
        // Same winner from a single thread and from several.
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| select_winner(&hyps, &loose, &v).unwrap());
        assert_eq!(one, got);
    }

    #[test]
    fn exact_ties_go_to_the_lowest_index() {
        let (points, radii) = exact_circles([5.0, 5.0], 50);
        let hyps = vec![[100.0, 100.0], [5.0, 5.0], [5.0, 5.0], [5.0, 5.0]];
        let v = Voters::new(&points, &radii, 0.4).unwrap();
        let mut loose = vec![0; 4];
        v.loose_counts(&hyps, &mut loose);
        assert_eq!(select_winner(&hyps, &loose, &v).unwrap(), (1, 50));
    }

    #[test]
    fn no_support_anywhere_gives_index_zero() {
        let (points, radii) = exact_circles([5.0, 5.0], 10);
        let hyps = vec![[f64::NAN; 2], [1e6, 0.0]];
        let v = Voters::new(&points, &radii, 0.4).unwrap();
        let mut loose = vec![0; 2];
        v.loose_counts(&hyps, &mut loose);
        assert_eq!(select_winner(&hyps, &loose, &v).unwrap(), (0, 0));
    }
}
