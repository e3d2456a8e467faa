//! Counter-based random numbers (SplitMix64 finaliser), so that every draw is a pure function of
//! (seed, task, purpose, counter): the vote's sampling is the same whatever the thread count, and
//! `kdfvote.voting.sampling` reproduces it exactly in NumPy.

const GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 output function: a bijective 64-bit mixer.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What a stream of draws is used for; each purpose gets an independent stream.
#[derive(Debug, Clone, Copy)]
#[repr(u64)]
pub enum Purpose {
    Voters = 0,
    Triplets = 1,
    /// Pairs of voters of the direction vote.
    Pairs = 2,
}

/// An independent stream of uniform 64-bit draws.
#[derive(Debug, Clone, Copy)]
pub struct Stream {
    key: u64,
}

impl Stream {
    /// The stream for one vote task (task = batch index * K + keypoint index).
    pub fn new(seed: u64, task: u64, purpose: Purpose) -> Self {
        let p = mix64((purpose as u64).wrapping_add(1).wrapping_mul(GAMMA));
        let key = mix64(mix64(seed ^ p).wrapping_add(task.wrapping_mul(GAMMA)));
        Stream { key }
    }

    /// Draw number `counter` of the stream.
    #[inline]
    pub fn draw(&self, counter: u64) -> u64 {
        mix64(
            self.key
                .wrapping_add(counter.wrapping_add(1).wrapping_mul(GAMMA)),
        )
    }

    /// Draw number `counter` mapped to [0, n) by a multiply-shift (Lemire); n < 2^32.
    #[inline]
    pub fn below(&self, counter: u64, n: u64) -> u64 {
        ((self.draw(counter) as u128 * n as u128) >> 64) as u64
    }
}

/// Keep `k` of `items` chosen uniformly without replacement (partial Fisher-Yates), in draw order.
/// With `k >= items.len()` every item is kept in its original order.
pub fn sample_without_replacement(items: &mut Vec<u32>, k: usize, stream: &Stream) {
    let n = items.len();
    if k >= n {
        return;
    }
    for i in 0..k {
        let j = i + stream.below(i as u64, (n - i) as u64) as usize;
        items.swap(i, j);
    }
    items.truncate(k);
}

/// Triplet number `i` of three distinct indices in [0, n), n >= 3 (a pure function of i, so that
/// triplets can be drawn lazily, without a buffer).
#[inline]
pub fn triplet(n: usize, i: u64, stream: &Stream) -> [usize; 3] {
    debug_assert!(n >= 3);
    let a = stream.below(3 * i, n as u64) as usize;
    let mut b = stream.below(3 * i + 1, n as u64 - 1) as usize;
    if b >= a {
        b += 1;
    }
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    let mut c = stream.below(3 * i + 2, n as u64 - 2) as usize;
    if c >= lo {
        c += 1;
    }
    if c >= hi {
        c += 1;
    }
    [a, b, c]
}

/// `count` triplets of three distinct indices in [0, n), n >= 3.
pub fn triplets(n: usize, count: usize, stream: &Stream) -> impl Iterator<Item = [usize; 3]> + '_ {
    (0..count as u64).map(move |i| triplet(n, i, stream))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mix64_matches_splitmix_reference() {
        // SplitMix64 seeded with 0: the first output is mix64(GAMMA).
        assert_eq!(mix64(GAMMA), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn below_stays_in_range() {
        let s = Stream::new(7, 3, Purpose::Voters);
        for c in 0..10_000 {
            assert!(s.below(c, 13) < 13);
        }
    }

    #[test]
    fn triplets_are_distinct_and_in_range() {
        let s = Stream::new(1, 0, Purpose::Triplets);
        for n in [3usize, 4, 10, 4096] {
            for t in triplets(n, 2000, &s) {
                assert!(t.iter().all(|&i| i < n));
                assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2], "{t:?}");
            }
        }
    }

    #[test]
    fn sampling_is_without_replacement() {
        let s = Stream::new(0, 0, Purpose::Voters);
        let mut items: Vec<u32> = (0..1000).collect();
        sample_without_replacement(&mut items, 300, &s);
        assert_eq!(items.len(), 300);
        let mut sorted = items.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 300);
    }

    #[test]
    fn streams_differ_by_task_and_purpose() {
        let a = Stream::new(0, 0, Purpose::Voters).draw(0);
        assert_ne!(a, Stream::new(0, 1, Purpose::Voters).draw(0));
        assert_ne!(a, Stream::new(0, 0, Purpose::Triplets).draw(0));
        assert_ne!(a, Stream::new(1, 0, Purpose::Voters).draw(0));
    }
}
