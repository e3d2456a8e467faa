//! Thread pools for the vote, safe across `fork()`.
//!
//! A rayon pool's worker threads do not survive `fork()`: a child (e.g. a PyTorch DataLoader
//! worker) that used the parent's pool would wait forever. Pools are therefore created lazily and
//! tagged with an epoch; after a fork the child calls [`forget_pools_after_fork`], which leaks the
//! parent's pools (their threads are gone, so they cannot be joined) and makes the next call build
//! fresh ones.

use crate::error::VoteError;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

static EPOCH: AtomicU64 = AtomicU64::new(0);
static POOLS: Mutex<Vec<(u64, usize, Arc<ThreadPool>)>> = Mutex::new(Vec::new());

/// Threads used when the caller does not say: `RAYON_NUM_THREADS`, else every core.
pub fn default_threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// A pool with `num_threads` threads (default: [`default_threads`]), reused between calls.
pub fn pool(num_threads: Option<usize>) -> Result<Arc<ThreadPool>, VoteError> {
    let n = match num_threads {
        Some(0) => {
            return Err(VoteError::Parameter {
                arg: "num_threads",
                expected: "None or an integer >= 1",
                got: "0".into(),
            })
        }
        Some(n) => n,
        None => default_threads(),
    };
    let epoch = EPOCH.load(Ordering::SeqCst);
    let mut pools = POOLS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, _, p)) = pools.iter().find(|(e, m, _)| *e == epoch && *m == n) {
        return Ok(p.clone());
    }
    let p = Arc::new(
        ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(|i| format!("kdfvote-{i}"))
            .build()
            .map_err(|e| VoteError::ThreadPool(e.to_string()))?,
    );
    pools.push((epoch, n, p.clone()));
    Ok(p)
}

/// Call in a forked child before any vote: drops (leaks) the pools inherited from the parent.
pub fn forget_pools_after_fork() {
    EPOCH.fetch_add(1, Ordering::SeqCst);
    let mut pools = POOLS.lock().unwrap_or_else(|e| e.into_inner());
    for entry in pools.drain(..) {
        std::mem::forget(entry);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // One test, not two: the epoch is global, so a concurrent test forgetting pools would race.
    #[test]
    fn pools_are_reused_sized_and_forgotten_after_fork() {
        let a = pool(Some(2)).unwrap();
        let b = pool(Some(2)).unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        assert_eq!(a.current_num_threads(), 2);
        assert!(pool(Some(0)).is_err());
        forget_pools_after_fork();
        let c = pool(Some(2)).unwrap();
        assert!(!Arc::ptr_eq(&a, &c));
        assert_eq!(c.install(|| 1 + 1), 2);
    }
}
