"""The vote's random sampling in NumPy, draw for draw the same as the Rust core's (``rng.rs``).

Every draw is a pure function of (seed, task, purpose, counter), with task = b * K + k, so the
native core, the NumPy reference and the torch backend all pick the same voters and triplets.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._checks import _check_int

_U64 = np.uint64
_GAMMA = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
_MASK = (1 << 64) - 1

PURPOSE_VOTERS = 0
PURPOSE_TRIPLETS = 1


def _mix_int(z: int) -> int:
    z &= _MASK
    z = ((z ^ (z >> 30)) * _M1) & _MASK
    z = ((z ^ (z >> 27)) * _M2) & _MASK
    return z ^ (z >> 31)


def _mix(z: np.ndarray) -> np.ndarray:
    # uint64 arithmetic wraps modulo 2**64, as in Rust's wrapping_mul.
    z = (z ^ (z >> _U64(30))) * _U64(_M1)
    z = (z ^ (z >> _U64(27))) * _U64(_M2)
    return z ^ (z >> _U64(31))


def stream_key(seed: int, task: int, purpose: int) -> int:
    """The key of the stream for one (seed, task, purpose)."""
    p = _mix_int((purpose + 1) * _GAMMA)
    return _mix_int(_mix_int(seed ^ p) + task * _GAMMA)


def draws(key: int, counters: np.ndarray) -> np.ndarray:
    """Uniform uint64 draws number ``counters`` of the stream ``key``."""
    c = np.asarray(counters, dtype=np.uint64)
    with np.errstate(over="ignore"):
        return _mix(_U64(key) + (c + _U64(1)) * _U64(_GAMMA))


def below(key: int, counters: np.ndarray, n: np.ndarray | int) -> np.ndarray:
    """Draws mapped to [0, n) by multiply-shift, floor(x * n / 2**64), for n < 2**32."""
    x = draws(key, counters)
    n = np.asarray(n, dtype=np.uint64)
    hi = x >> _U64(32)
    lo = x & _U64(0xFFFFFFFF)
    # floor(x*n / 2^64) = floor((hi*n + floor(lo*n / 2^32)) / 2^32); no term overflows for n < 2^32.
    return ((hi * n + ((lo * n) >> _U64(32))) >> _U64(32)).astype(np.int64)


def _counts(**values: Any) -> tuple[int, ...]:
    """Each value an integer >= 0 (a float would silently draw another sample), in order."""
    return tuple(_check_int(name, v, 0) for name, v in values.items())


def sample_voters(candidates: np.ndarray, n_voters: int, seed: int, task: int) -> np.ndarray:
    """``n_voters`` of ``candidates`` without replacement (partial Fisher-Yates), in draw order.

    With ``n_voters >= len(candidates)`` all candidates are kept in their order.
    """
    n_voters, seed, task = _counts(n_voters=n_voters, seed=seed, task=task)
    n = len(candidates)
    if n_voters >= n:
        return candidates.copy()
    key = stream_key(seed, task, PURPOSE_VOTERS)
    i = np.arange(n_voters)
    j = i + below(key, i, n - i)
    out = candidates.copy()
    for a, b in zip(i.tolist(), j.tolist(), strict=True):
        out[a], out[b] = out[b], out[a]
    return out[:n_voters]


def sample_triplets(n: int, count: int, seed: int, task: int) -> np.ndarray:
    """(count, 3) int64 triplets of distinct indices in [0, n), n >= 3."""
    n, count, seed, task = _counts(n=n, count=count, seed=seed, task=task)
    if n < 3:
        raise ValueError(f"n: expected an integer >= 3, got {n}")
    key = stream_key(seed, task, PURPOSE_TRIPLETS)
    i = np.arange(count, dtype=np.int64) * 3
    a = below(key, i, n)
    b = below(key, i + 1, n - 1)
    b = b + (b >= a)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c = below(key, i + 2, n - 2)
    c = c + (c >= lo)
    c = c + (c >= hi)
    return np.stack([a, b, c], axis=1)
