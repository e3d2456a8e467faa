//! The float32 inlier-counting kernel: the innermost loop of the vote.
//!
//! Each voter is a pair of squared-distance bounds; a hypothesis h counts the voters whose
//! lo2 < ‖h − p‖² < hi2. Coordinates are f32 relative to an origin near the voters, so the kernel
//! has twice the SIMD lanes of an f64 one (16 on AVX-512, 8 on AVX2). Its bounds are widened or
//! narrowed by a margin that covers every f32 rounding (see `score.rs`): the counts it returns
//! bracket the exact f64 counts, and the vote decides the winner in f64 (`winner.rs`), so the
//! kernel's precision never changes a result.
//!
//! The AVX-512 and AVX2 paths are chosen at run time (the wheel must run on older CPUs); the
//! portable path is plain Rust that LLVM vectorises for NEON and SSE.

use crate::alloc::AllocError;
use crate::error::VoteError;

/// Voters per SIMD step; the arrays are padded to a multiple of it with voters that never count.
pub const LANES: usize = 16;

/// Hypotheses scored together: each voter is loaded once for all of them.
const GROUP: usize = 4;

/// Voters in the kernel's layout (structure of arrays, relative coordinates, padded).
///
/// Invariant, which the kernel's unchecked SIMD loads rely on: the four columns `x`, `y`, `lo2`,
/// `hi2` have the same length, a multiple of [`LANES`], and the padding voters have empty bounds
/// (lo2 = +inf, hi2 = -inf), so that no hypothesis counts them. The fields are private and
/// [`KernelVoters::new`] is the only way to fill them, so safe code cannot break it:
///
/// ```
/// use kdfvote_core::kernel::{count, KernelVoters, LANES};
/// let v = KernelVoters::new(vec![0.0; 3], vec![0.0; 3], vec![-1.0; 3], vec![1.0; 3]).unwrap();
/// assert_eq!(v.len(), LANES); // padded
/// let mut out = [0];
/// count(&v, &[[0.5, 0.0]], &mut out);
/// assert_eq!(out, [3]);
/// // Columns of other lengths are refused before any kernel sees them.
/// assert!(KernelVoters::new(vec![0.0; 3], vec![0.0; 2], vec![-1.0; 3], vec![1.0; 3]).is_err());
/// ```
///
/// ```compile_fail
/// // The columns cannot be set (or shortened) from outside: the fields are private.
/// let v = kdfvote_core::kernel::KernelVoters {
///     x: vec![0.0; 16],
///     y: vec![],
///     lo2: vec![-1.0; 16],
///     hi2: vec![1.0; 16],
/// };
/// ```
#[derive(Debug, Clone, Default)]
pub struct KernelVoters {
    x: Vec<f32>,
    y: Vec<f32>,
    lo2: Vec<f32>,
    hi2: Vec<f32>,
}

impl KernelVoters {
    /// Voters i = 0..n at (x[i], y[i]) (relative f32 coordinates), counting a hypothesis at squared
    /// distance d² when lo2[i] < d² < hi2[i]; padded to a multiple of [`LANES`] with voters no
    /// hypothesis can hit (empty bounds). Columns with room for the padding are not moved.
    ///
    /// # Errors
    /// [`VoteError::Shape`] naming the column whose length differs from `x`'s;
    /// [`VoteError::OutOfMemory`] when the padding cannot be allocated.
    pub fn new(x: Vec<f32>, y: Vec<f32>, lo2: Vec<f32>, hi2: Vec<f32>) -> Result<Self, VoteError> {
        let n = x.len();
        for (arg, column) in [("y", &y), ("lo2", &lo2), ("hi2", &hi2)] {
            if column.len() != n {
                return Err(VoteError::Shape {
                    arg,
                    expected: format!("{n} values to match x"),
                    got: column.len().to_string(),
                });
            }
        }
        let padded = n.next_multiple_of(LANES);
        let mut v = KernelVoters { x, y, lo2, hi2 };
        for (column, pad) in [
            (&mut v.x, 0.0),
            (&mut v.y, 0.0),
            (&mut v.lo2, f32::INFINITY),
            (&mut v.hi2, f32::NEG_INFINITY),
        ] {
            column
                .try_reserve_exact(padded - n)
                .map_err(|_| AllocError {
                    arg: "n_voters",
                    bytes: padded.saturating_mul(std::mem::size_of::<f32>()),
                })?;
            column.resize(padded, pad);
        }
        Ok(v)
    }

    /// Voters, padding included (a multiple of [`LANES`]).
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// x coordinates, padding included.
    pub fn x(&self) -> &[f32] {
        &self.x
    }

    /// y coordinates, padding included.
    pub fn y(&self) -> &[f32] {
        &self.y
    }

    /// Lower squared bounds, padding (+inf) included.
    pub fn lo2(&self) -> &[f32] {
        &self.lo2
    }

    /// Upper squared bounds, padding (-inf) included.
    pub fn hi2(&self) -> &[f32] {
        &self.hi2
    }

    /// The four columns of voters `start..end`, in the order x, y, lo2, hi2: each exactly
    /// `end - start` long (the slicing checks the range against the columns), and that length a
    /// whole number of SIMD steps (asserted). A loop over them in steps of [`LANES`], or of any
    /// divisor of it, therefore never reads past their end.
    #[inline]
    fn steps(&self, start: usize, end: usize) -> [&[f32]; 4] {
        assert!(
            start <= end && (end - start).is_multiple_of(LANES),
            "voters {start}..{end} are not whole SIMD steps"
        );
        [
            &self.x[start..end],
            &self.y[start..end],
            &self.lo2[start..end],
            &self.hi2[start..end],
        ]
    }
}

/// Which instruction set the kernel runs on, detected once per call of [`count`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    Avx512,
    Avx2,
    Portable,
}

/// The best instruction set this CPU supports.
pub fn detect() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Isa::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Isa::Avx2;
        }
    }
    Isa::Portable
}

/// Inlier counts of `hyps` (relative f32 coordinates) into `out`, on the best ISA.
pub fn count(v: &KernelVoters, hyps: &[[f32; 2]], out: &mut [u32]) {
    count_on(detect(), v, hyps, out)
}

/// [`count`] on a given ISA (tests compare the paths). An ISA the CPU lacks falls back to portable.
pub fn count_on(isa: Isa, v: &KernelVoters, hyps: &[[f32; 2]], out: &mut [u32]) {
    count_range_on(isa, v, 0..v.len(), hyps, out)
}

/// Loose and tight counts of `hyps` on the voters in `range` in one pass: `loose` and `tight`
/// are layouts of the same voters (same coordinates, other bounds), so d² is computed once for
/// both. Counts go to `loose_out` and `tight_out`. The range starts at a multiple of [`LANES`]
/// and ends at one or at the last voter (see `checked_range`).
pub fn count_range_pair(
    loose: &KernelVoters,
    tight: &KernelVoters,
    range: std::ops::Range<usize>,
    hyps: &[[f32; 2]],
    loose_out: &mut [u32],
    tight_out: &mut [u32],
) {
    count_range_pair_on(detect(), loose, tight, range, hyps, loose_out, tight_out)
}

fn count_range_pair_on(
    isa: Isa,
    loose: &KernelVoters,
    tight: &KernelVoters,
    range: std::ops::Range<usize>,
    hyps: &[[f32; 2]],
    loose_out: &mut [u32],
    tight_out: &mut [u32],
) {
    assert_eq!(hyps.len(), loose_out.len());
    assert_eq!(hyps.len(), tight_out.len());
    assert_eq!(loose.len(), tight.len(), "layouts of the same voters");
    #[cfg(target_arch = "x86_64")]
    {
        if isa == Isa::Avx512 && std::arch::is_x86_feature_detected!("avx512f") {
            let end = checked_range(loose, &range);
            // SAFETY: `count_pair_avx512` needs only AVX-512F, which the CPU has (checked just
            // above); its loads are bounds-checked by `KernelVoters::steps`.
            return unsafe {
                x86::count_pair_avx512(loose, tight, range.start, end, hyps, loose_out, tight_out)
            };
        }
    }
    // Elsewhere two passes on the best ISA (AVX2 has too few registers for both at once).
    count_range_on(isa, loose, range.clone(), hyps, loose_out);
    count_range_on(isa, tight, range, hyps, tight_out);
}

/// Voters counted into one packed accumulator before it is summed (a multiple of [`LANES`]):
/// both counts share it, tight in the low 16 bits and loose in the high 16, so a count must stay
/// below 2^16. One horizontal sum per hypothesis instead of two: for a preemptive block of 64
/// voters the sums were a third of the work.
const PACKED_MAX: usize = 0xFFF0;
const _: () = assert!(PACKED_MAX.is_multiple_of(LANES) && PACKED_MAX < 1 << 16);

/// The end of `range` rounded up to a whole SIMD step, after checking that the range is a
/// block of whole steps (a range may end inside a step only where the rest is padding, which
/// never counts).
fn checked_range(v: &KernelVoters, range: &std::ops::Range<usize>) -> usize {
    assert_eq!(v.len() % LANES, 0, "voters must be padded");
    let end = range.end.next_multiple_of(LANES);
    assert!(
        range.start.is_multiple_of(LANES)
            && range.start <= range.end
            && end <= v.len()
            && v.lo2[range.end..end].iter().all(|&lo| lo == f32::INFINITY),
        "range {range:?} is not a block of whole SIMD steps within {} voters",
        v.len()
    );
    end
}

fn count_range_on(
    isa: Isa,
    v: &KernelVoters,
    range: std::ops::Range<usize>,
    hyps: &[[f32; 2]],
    out: &mut [u32],
) {
    assert_eq!(hyps.len(), out.len());
    let (start, end) = (range.start, checked_range(v, &range));
    #[cfg(target_arch = "x86_64")]
    {
        if isa == Isa::Avx512 && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: `count_avx512` needs only AVX-512F, which the CPU has (checked just above);
            // its loads are bounds-checked by `KernelVoters::steps`.
            return unsafe { x86::count_avx512(v, start, end, hyps, out) };
        }
        if isa != Isa::Portable
            && std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: `count_avx2` needs only AVX2 and FMA, which the CPU has (checked just
            // above); its loads are bounds-checked by `KernelVoters::steps`.
            return unsafe { x86::count_avx2(v, start, end, hyps, out) };
        }
    }
    let _ = isa;
    count_portable(v, start, end, hyps, out)
}

/// Groups of [`GROUP`] hypotheses; the last is filled with NaN, which no voter supports.
#[inline(always)]
fn groups(hyps: &[[f32; 2]]) -> impl Iterator<Item = [[f32; 2]; GROUP]> + '_ {
    hyps.chunks(GROUP).map(|c| {
        let mut g = [[f32::NAN; 2]; GROUP];
        g[..c.len()].copy_from_slice(c);
        g
    })
}

fn count_portable(v: &KernelVoters, start: usize, end: usize, hyps: &[[f32; 2]], out: &mut [u32]) {
    let [x, y, lo, hi] = v.steps(start, end);
    for (g, o) in groups(hyps).zip(out.chunks_mut(GROUP)) {
        let mut acc = [[0u32; LANES]; GROUP];
        for (((x, y), lo), hi) in x
            .chunks_exact(LANES)
            .zip(y.chunks_exact(LANES))
            .zip(lo.chunks_exact(LANES))
            .zip(hi.chunks_exact(LANES))
        {
            for j in 0..GROUP {
                for l in 0..LANES {
                    let dx = g[j][0] - x[l];
                    let dy = g[j][1] - y[l];
                    let d2 = dx * dx + dy * dy;
                    acc[j][l] += ((d2 > lo[l]) & (d2 < hi[l])) as u32;
                }
            }
        }
        for (o, a) in o.iter_mut().zip(acc) {
            *o = a.iter().sum();
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{groups, KernelVoters, GROUP, LANES, PACKED_MAX};
    use std::arch::x86_64::*;

    /// 16 f32 lanes; the inlier test is a mask compare and a masked increment.
    #[target_feature(enable = "avx512f")]
    pub(super) fn count_avx512(
        v: &KernelVoters,
        start: usize,
        end: usize,
        hyps: &[[f32; 2]],
        out: &mut [u32],
    ) {
        let [x, y, lo, hi] = v.steps(start, end);
        let n = x.len();
        let one = _mm512_set1_epi32(1);
        for (g, o) in groups(hyps).zip(out.chunks_mut(GROUP)) {
            let hx: [__m512; GROUP] = std::array::from_fn(|j| _mm512_set1_ps(g[j][0]));
            let hy: [__m512; GROUP] = std::array::from_fn(|j| _mm512_set1_ps(g[j][1]));
            let mut acc = [_mm512_setzero_si512(); GROUP];
            let mut i = 0;
            while i < n {
                // SAFETY: i + LANES <= n: i is a multiple of LANES below n, which is one too, and
                // each of the four slices is n long (both from `steps`).
                let (x, y, lo, hi) = unsafe {
                    (
                        _mm512_loadu_ps(x.as_ptr().add(i)),
                        _mm512_loadu_ps(y.as_ptr().add(i)),
                        _mm512_loadu_ps(lo.as_ptr().add(i)),
                        _mm512_loadu_ps(hi.as_ptr().add(i)),
                    )
                };
                for j in 0..GROUP {
                    let dx = _mm512_sub_ps(hx[j], x);
                    let dy = _mm512_sub_ps(hy[j], y);
                    let d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
                    let above = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(d2, lo);
                    let inside = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(above, d2, hi);
                    acc[j] = _mm512_mask_add_epi32(acc[j], inside, acc[j], one);
                }
                i += LANES;
            }
            for (o, a) in o.iter_mut().zip(acc) {
                *o = _mm512_reduce_add_epi32(a) as u32;
            }
        }
    }

    /// Loose and tight counts in one pass: d² once, compared with both layouts' bounds. Both
    /// counts share one accumulator per hypothesis (tight in the low 16 bits, loose in the high
    /// 16), summed and cleared every [`PACKED_MAX`] voters so neither can carry into the other.
    #[target_feature(enable = "avx512f")]
    pub(super) fn count_pair_avx512(
        loose: &KernelVoters,
        tight: &KernelVoters,
        start: usize,
        end: usize,
        hyps: &[[f32; 2]],
        loose_out: &mut [u32],
        tight_out: &mut [u32],
    ) {
        let [x, y, lo_l, hi_l] = loose.steps(start, end);
        let [_, _, lo_t, hi_t] = tight.steps(start, end);
        let n = x.len();
        let (one_t, one_l) = (_mm512_set1_epi32(1), _mm512_set1_epi32(1 << 16));
        let outs = loose_out.chunks_mut(GROUP).zip(tight_out.chunks_mut(GROUP));
        for (g, (lo_o, ti_o)) in groups(hyps).zip(outs) {
            let hx: [__m512; GROUP] = std::array::from_fn(|j| _mm512_set1_ps(g[j][0]));
            let hy: [__m512; GROUP] = std::array::from_fn(|j| _mm512_set1_ps(g[j][1]));
            let (mut lo_sum, mut ti_sum) = ([0u32; GROUP], [0u32; GROUP]);
            let mut part = 0;
            while part < n {
                let part_end = (part + PACKED_MAX).min(n);
                let mut acc = [_mm512_setzero_si512(); GROUP];
                let mut i = part;
                while i < part_end {
                    // SAFETY: i + LANES <= part_end <= n: i and part are multiples of LANES
                    // (so is PACKED_MAX, asserted at compile time), and so is n, the length of
                    // each of the six slices (all from `steps` over the same range).
                    let (x, y, lo_l, hi_l, lo_t, hi_t) = unsafe {
                        (
                            _mm512_loadu_ps(x.as_ptr().add(i)),
                            _mm512_loadu_ps(y.as_ptr().add(i)),
                            _mm512_loadu_ps(lo_l.as_ptr().add(i)),
                            _mm512_loadu_ps(hi_l.as_ptr().add(i)),
                            _mm512_loadu_ps(lo_t.as_ptr().add(i)),
                            _mm512_loadu_ps(hi_t.as_ptr().add(i)),
                        )
                    };
                    for j in 0..GROUP {
                        let dx = _mm512_sub_ps(hx[j], x);
                        let dy = _mm512_sub_ps(hy[j], y);
                        let d2 = _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dx, dx));
                        let in_l = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(
                            _mm512_cmp_ps_mask::<_CMP_GT_OQ>(d2, lo_l),
                            d2,
                            hi_l,
                        );
                        let in_t = _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(
                            _mm512_cmp_ps_mask::<_CMP_GT_OQ>(d2, lo_t),
                            d2,
                            hi_t,
                        );
                        acc[j] = _mm512_mask_add_epi32(acc[j], in_l, acc[j], one_l);
                        acc[j] = _mm512_mask_add_epi32(acc[j], in_t, acc[j], one_t);
                    }
                    i += LANES;
                }
                for j in 0..GROUP {
                    let both = _mm512_reduce_add_epi32(acc[j]) as u32;
                    lo_sum[j] += both >> 16;
                    ti_sum[j] += both & 0xFFFF;
                }
                part = part_end;
            }
            lo_o.copy_from_slice(&lo_sum[..lo_o.len()]);
            ti_o.copy_from_slice(&ti_sum[..ti_o.len()]);
        }
    }

    /// 8 f32 lanes; a passing compare is all ones (-1), so subtracting it counts.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn count_avx2(
        v: &KernelVoters,
        start: usize,
        end: usize,
        hyps: &[[f32; 2]],
        out: &mut [u32],
    ) {
        const W: usize = 8;
        const { assert!(LANES.is_multiple_of(W)) };
        let [x, y, lo, hi] = v.steps(start, end);
        let n = x.len();
        for (g, o) in groups(hyps).zip(out.chunks_mut(GROUP)) {
            let hx: [__m256; GROUP] = std::array::from_fn(|j| _mm256_set1_ps(g[j][0]));
            let hy: [__m256; GROUP] = std::array::from_fn(|j| _mm256_set1_ps(g[j][1]));
            let mut acc = [_mm256_setzero_si256(); GROUP];
            let mut i = 0;
            while i < n {
                // SAFETY: i + W <= n: i is a multiple of W below n, which is a multiple of
                // LANES and so of W (asserted at compile time), and each of the four slices is
                // n long (both from `steps`).
                let (x, y, lo, hi) = unsafe {
                    (
                        _mm256_loadu_ps(x.as_ptr().add(i)),
                        _mm256_loadu_ps(y.as_ptr().add(i)),
                        _mm256_loadu_ps(lo.as_ptr().add(i)),
                        _mm256_loadu_ps(hi.as_ptr().add(i)),
                    )
                };
                for j in 0..GROUP {
                    let dx = _mm256_sub_ps(hx[j], x);
                    let dy = _mm256_sub_ps(hy[j], y);
                    let d2 = _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx));
                    let m = _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_GT_OQ>(d2, lo),
                        _mm256_cmp_ps::<_CMP_LT_OQ>(d2, hi),
                    );
                    acc[j] = _mm256_sub_epi32(acc[j], _mm256_castps_si256(m));
                }
                i += W;
            }
            for (o, a) in o.iter_mut().zip(acc) {
                let mut lanes = [0u32; W];
                // SAFETY: `lanes` is an array of W = 8 u32, exactly one 256-bit vector: the store
                // stays inside it.
                unsafe { _mm256_storeu_si256(lanes.as_mut_ptr().cast(), a) };
                *o = lanes.iter().sum();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The columns of n test voters (unpadded).
    fn columns(n: usize) -> [Vec<f32>; 4] {
        let r = |i: usize| (i % 13) as f32 * 1.7;
        [
            (0..n).map(|i| (i % 11) as f32 - 5.0).collect(),
            (0..n).map(|i| (i / 11) as f32 - 3.0).collect(),
            (0..n)
                .map(|i| {
                    if r(i) > 0.4 {
                        (r(i) - 0.4).powi(2)
                    } else {
                        -1.0
                    }
                })
                .collect(),
            (0..n).map(|i| (r(i) + 0.4).powi(2)).collect(),
        ]
    }

    fn layout([x, y, lo2, hi2]: [Vec<f32>; 4]) -> KernelVoters {
        KernelVoters::new(x, y, lo2, hi2).unwrap()
    }

    fn voters(n: usize) -> KernelVoters {
        layout(columns(n))
    }

    /// Whether voter i of v supports h, written out.
    fn supports(v: &KernelVoters, i: usize, h: [f32; 2]) -> bool {
        let (dx, dy) = (h[0] - v.x()[i], h[1] - v.y()[i]);
        let d2 = dx * dx + dy * dy;
        d2 > v.lo2()[i] && d2 < v.hi2()[i]
    }

    fn naive(v: &KernelVoters, h: [f32; 2]) -> u32 {
        (0..v.len()).filter(|&i| supports(v, i, h)).count() as u32
    }

    #[test]
    fn every_isa_counts_like_the_scalar_loop() {
        // 77 voters (padded to 80) and 7 hypotheses (a group of 4 and a partial group).
        let v = voters(77);
        let hyps: Vec<[f32; 2]> = (0..7)
            .map(|i| [i as f32 * 0.73 - 2.0, 1.5 - i as f32 * 0.41])
            .chain([[f32::NAN, 0.0]])
            .collect();
        let want: Vec<u32> = hyps.iter().map(|&h| naive(&v, h)).collect();
        assert!(want.iter().any(|&c| c > 3));
        assert_eq!(*want.last().unwrap(), 0);
        for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
            let mut got = vec![0; hyps.len()];
            count_on(isa, &v, &hyps, &mut got);
            assert_eq!(got, want, "{isa:?}");
        }
    }

    #[test]
    fn a_range_counts_only_its_voters() {
        let v = voters(77); // padded to 80: blocks [0, 32), [32, 64), [64, 77)
        let hyps: Vec<[f32; 2]> = (0..5).map(|i| [i as f32 * 0.9 - 2.0, 0.7]).collect();
        for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
            let mut total = vec![0u32; hyps.len()];
            for range in [0..32, 32..64, 64..77] {
                let mut got = vec![0; hyps.len()];
                count_range_on(isa, &v, range.clone(), &hyps, &mut got);
                for (j, &h) in hyps.iter().enumerate() {
                    let want = range.clone().filter(|&i| supports(&v, i, h)).count() as u32;
                    assert_eq!(got[j], want, "{isa:?} {range:?}");
                    total[j] += got[j];
                }
            }
            let mut all = vec![0; hyps.len()];
            count_on(isa, &v, &hyps, &mut all);
            assert_eq!(total, all);
        }
    }

    #[test]
    fn pair_counts_are_the_two_layouts_counts() {
        let loose = voters(77);
        let [x, y, mut lo2, mut hi2] = columns(77);
        for (lo, hi) in lo2.iter_mut().zip(hi2.iter_mut()) {
            (*lo, *hi) = (*lo + 0.3, *hi - 0.3);
        }
        let tight = layout([x, y, lo2, hi2]);
        let hyps: Vec<[f32; 2]> = (0..9).map(|i| [i as f32 * 0.61 - 2.5, 0.9]).collect();
        for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
            for range in [0..32, 32..77, 0..77] {
                let (mut l, mut t) = (vec![0; 9], vec![0; 9]);
                count_range_pair_on(isa, &loose, &tight, range.clone(), &hyps, &mut l, &mut t);
                let (mut wl, mut wt) = (vec![0; 9], vec![0; 9]);
                count_range_on(Isa::Portable, &loose, range.clone(), &hyps, &mut wl);
                count_range_on(Isa::Portable, &tight, range.clone(), &hyps, &mut wt);
                assert_eq!((l, t), (wl, wt), "{isa:?} {range:?}");
            }
        }
    }

    #[test]
    fn packed_counts_hold_up_to_their_limit_and_past_it() {
        // Every voter supports every (finite) hypothesis in `all`; none does in `none`.
        let layout = |n: usize, lo: f32, hi: f32| {
            layout([
                (0..n).map(|i| (i % 100) as f32).collect(),
                (0..n).map(|i| (i / 100) as f32).collect(),
                vec![lo; n],
                vec![hi; n],
            ])
        };
        let hyps = [[1.5f32, 2.5], [-3.0, 40.0], [7.0, 7.0]];
        for n in [
            PACKED_MAX - 15,
            PACKED_MAX,
            PACKED_MAX + 1,
            3 * PACKED_MAX + 40,
        ] {
            let all = layout(n, -1.0, f32::INFINITY);
            let none = layout(n, f32::INFINITY, f32::NEG_INFINITY);
            for isa in [Isa::Avx512, Isa::Portable] {
                let (mut l, mut t) = ([0; 3], [0; 3]);
                count_range_pair_on(isa, &all, &none, 0..n, &hyps, &mut l, &mut t);
                assert_eq!((l, t), ([n as u32; 3], [0; 3]), "{isa:?} n = {n}");
                count_range_pair_on(isa, &none, &all, 0..n, &hyps, &mut l, &mut t);
                assert_eq!((l, t), ([0; 3], [n as u32; 3]), "{isa:?} n = {n}");
            }
        }
    }

    #[test]
    #[should_panic(expected = "not a block")]
    fn a_range_off_the_simd_steps_is_refused() {
        count_range_on(Isa::Portable, &voters(77), 3..32, &[[0.0, 0.0]], &mut [0]);
    }

    #[test]
    #[should_panic(expected = "not a block")]
    fn a_range_ending_inside_a_step_of_real_voters_is_refused() {
        count_range_on(Isa::Portable, &voters(77), 0..40, &[[0.0, 0.0]], &mut [0]);
    }

    #[test]
    fn padding_never_counts() {
        let v = layout([vec![], vec![], vec![], vec![]]);
        assert!(v.is_empty());
        let v = layout([vec![0.0], vec![0.0], vec![-1.0], vec![1.0]]);
        assert_eq!(v.len(), LANES);
        let mut out = [0u32; 2];
        count(&v, &[[0.0, 0.0], [0.0, 0.5]], &mut out);
        assert_eq!(out, [1, 1]);
    }

    #[test]
    fn the_constructor_pads_every_column_alike() {
        for n in [0, 1, 15, 16, 17, 77] {
            let v = voters(n);
            let padded = n.next_multiple_of(LANES);
            for column in [v.x(), v.y(), v.lo2(), v.hi2()] {
                assert_eq!(column.len(), padded, "n = {n}");
            }
            assert!(v.lo2()[n..].iter().all(|&lo| lo == f32::INFINITY));
            assert!(v.hi2()[n..].iter().all(|&hi| hi == f32::NEG_INFINITY));
            assert_eq!(&v.x()[..n], &columns(n)[0][..]);
        }
    }

    #[test]
    fn columns_of_other_lengths_cannot_reach_the_kernel() {
        // Any column shorter or longer than x is refused by name; there is no other way to make
        // a layout (the fields are private; see the compile_fail example on `KernelVoters`).
        for (j, arg) in [(1, "y"), (2, "lo2"), (3, "hi2")] {
            for len in [0, 16, 33, 40] {
                let mut c = columns(32);
                c[j] = vec![0.0; len];
                let [x, y, lo2, hi2] = c;
                match KernelVoters::new(x, y, lo2, hi2) {
                    Err(VoteError::Shape { arg: a, got, .. }) => {
                        assert_eq!((a, got), (arg, len.to_string()))
                    }
                    other => panic!("{arg} of {len}: {other:?}"),
                }
            }
        }
        // x itself shorter than the others: the others are named.
        let [_, y, lo2, hi2] = columns(32);
        assert!(matches!(
            KernelVoters::new(vec![0.0; 31], y, lo2, hi2),
            Err(VoteError::Shape { arg: "y", .. })
        ));
    }

    #[test]
    #[should_panic(expected = "layouts of the same voters")]
    fn pair_layouts_of_other_lengths_are_refused() {
        let (loose, tight) = (voters(77), voters(33));
        let (mut l, mut t) = ([0; 1], [0; 1]);
        count_range_pair(&loose, &tight, 0..32, &[[0.0, 0.0]], &mut l, &mut t);
    }

    #[test]
    fn a_range_past_the_voters_is_refused_on_every_isa() {
        let v = voters(32);
        for isa in [Isa::Avx512, Isa::Avx2, Isa::Portable] {
            let r = std::panic::catch_unwind(|| {
                count_range_on(isa, &v, 32..48, &[[0.0, 0.0]], &mut [0]);
            });
            assert!(r.is_err(), "{isa:?}");
        }
    }

    #[test]
    #[should_panic]
    fn fewer_outputs_than_hypotheses_are_refused() {
        count(&voters(16), &[[0.0, 0.0], [1.0, 1.0]], &mut [0]);
    }
}
