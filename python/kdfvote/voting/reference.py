"""The distance vote in plain NumPy: the oracle the Rust core is tested against.

Same rules, same sampling (:mod:`kdfvote.voting.sampling`) and same order of operations as the
core, written for clarity rather than speed. ``hypotheses`` and ``score`` have the signatures of
their ``kdfvote._core`` twins.
"""

from __future__ import annotations

import math

import numpy as np

from . import sampling
from ._inputs import VoteResult, _VoteInputs, prepare_inputs

__all__ = [
    "hypotheses",
    "intersect",
    "preemptive_winner",
    "refine",
    "refine_log",
    "refine_voted",
    "refine_winner",
    "score",
    "select_winner",
    "stride_order",
    "vote",
]

#: Centres closer than this (pixels) are coincident: their circles define no hypothesis.
COINCIDENT_EPS = 1e-9

# Hypothesis 3t + j comes from pair j of triplet t: (i1, i2 | i3), (i2, i3 | i1), (i3, i1 | i2).
_PAIRS = ((0, 1, 2), (1, 2, 0), (2, 0, 1))


def intersect(
    c1: np.ndarray, r1: np.ndarray, c2: np.ndarray, r2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersections of circles (c1, r1) and (c2, r2), vectorised over leading axes.

    Args:
        c1, c2: (..., 2) centres. r1, r2: (...) radii.

    Returns:
        (first, second, valid): (..., 2) points and a (...) bool. Circles that meet give their two
        intersections (equal when tangent). Circles that do not meet give twice the compromise
        point on the line of centres, midway between the circles' nearest boundary points.
        Coincident centres give NaN and ``valid`` False.
    """
    d_vec = c2 - c1
    d = np.sqrt(d_vec[..., 0] * d_vec[..., 0] + d_vec[..., 1] * d_vec[..., 1])
    valid = d >= COINCIDENT_EPS
    # Coincident (d < eps) entries may divide by ~0 and overflow; they are masked to NaN below.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ux, uy = d_vec[..., 0] / d, d_vec[..., 1] / d
        a = (d * d + r1 * r1 - r2 * r2) / (2.0 * d)
        h2 = r1 * r1 - a * a
        meet = h2 >= 0.0
        h = np.sqrt(np.where(meet, h2, 0.0))
        bx, by = c1[..., 0] + a * ux, c1[..., 1] + a * uy
        first = np.stack([bx - h * uy, by + h * ux], axis=-1)
        second = np.stack([bx + h * uy, by - h * ux], axis=-1)
        t = np.where(
            d > r1 + r2,
            0.5 * (d + r1 - r2),
            np.where(r1 >= r2, 0.5 * (d + r1 + r2), 0.5 * (d - r1 - r2)),
        )
        comp = np.stack([c1[..., 0] + t * ux, c1[..., 1] + t * uy], axis=-1)
    first = np.where(meet[..., None], first, comp)
    second = np.where(meet[..., None], second, comp)
    first[~valid] = np.nan
    second[~valid] = np.nan
    return first, second, valid


def _circle_residual(h: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    dx, dy = h[..., 0] - c[..., 0], h[..., 1] - c[..., 1]
    return np.abs(np.sqrt(dx * dx + dy * dy) - r)


def _as(x, dtype, name: str) -> np.ndarray:
    """``x`` as a ``dtype`` (float64 or int64) array, converting nothing that numpy would coerce:
    an int64 argument takes integer data only (numpy would truncate floats), a float64 one
    integers and floats (not complex numbers, bools, strings or objects, whose ``None`` numpy
    turns into NaN). Errors name the argument, as the native twins' do."""
    integer = np.dtype(dtype).kind == "i"
    what = "integers" if integer else "real numbers"
    try:
        raw = np.asarray(x)
    except (TypeError, ValueError, OverflowError) as e:
        raise TypeError(f"{name}: expected an array-like of {what} ({e})") from None
    if raw.dtype.kind not in ("iu" if integer else "iuf"):
        raise TypeError(f"{name}: expected an array-like of {what}, got dtype {raw.dtype}")
    return raw.astype(dtype, copy=False)


def _distances(radii: np.ndarray, name: str = "radii") -> np.ndarray:
    """``radii`` unchanged, or a ValueError naming the first distance that is not finite and >= 0
    (as ``_core``'s twins)."""
    bad = ~(np.isfinite(radii) & (radii >= 0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name}: expected finite distances >= 0, found {radii[i]} at index {i}")
    return radii


def hypotheses(points: np.ndarray, radii: np.ndarray, triplets: np.ndarray) -> np.ndarray:
    """Three keypoint hypotheses per triplet of voters.

    Args:
        points: (P, 2) voter pixels (x, y). radii: (P,) their distances, finite and >= 0.
        triplets: (N, 3) integer indices into points (an integer dtype: floats are refused,
            not truncated).

    Returns:
        (3N, 2) float64; hypothesis 3t + j is pair j of triplet t, the intersection closer to the
        third circle (the first on a tie); NaN where the pair's centres coincide.
    """
    points = _as(points, np.float64, "points")
    radii = _as(radii, np.float64, "radii")
    triplets = _as(triplets, np.int64, "triplets")
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points: expected shape (P, 2), got {points.shape}")
    if radii.shape != (len(points),):
        raise ValueError(
            f"radii: expected shape ({len(points)},) to match points, got {radii.shape}"
        )
    _distances(radii)
    if triplets.ndim != 2 or triplets.shape[1] != 3:
        raise ValueError(f"triplets: expected shape (N, 3), got {triplets.shape}")
    if triplets.size and (triplets.min() < 0 or triplets.max() >= len(points)):
        bad = triplets[(triplets < 0) | (triplets >= len(points))][0]
        raise IndexError(f"triplets: index {bad} out of range for {len(points)} points")
    out = np.empty((len(triplets), 3, 2))
    for j, (a, b, c) in enumerate(_PAIRS):
        ia, ib, ic = triplets[:, a], triplets[:, b], triplets[:, c]
        first, second, _ = intersect(points[ia], radii[ia], points[ib], radii[ib])
        take_second = _circle_residual(second, points[ic], radii[ic]) < _circle_residual(
            first, points[ic], radii[ic]
        )
        out[:, j] = np.where(take_second[:, None], second, first)
    return out.reshape(-1, 2)


def score(hyps: np.ndarray, points: np.ndarray, radii: np.ndarray, threshold: float) -> np.ndarray:
    """Inlier count of each hypothesis: voters p with | ||h - p|| - D_p | < threshold.

    Args:
        hyps: (M, 2). points: (P, 2). radii: (P,), finite and >= 0. threshold: > 0 pixels.

    Returns:
        (M,) int64; 0 for a NaN hypothesis.
    """
    if isinstance(threshold, (bool, np.bool_)) or not isinstance(
        threshold, (int, float, np.integer, np.floating)
    ):
        raise TypeError(f"threshold: expected a finite number > 0, got {threshold!r}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold: expected a finite number > 0, got {threshold}")
    hyps = _as(hyps, np.float64, "hyps")
    points = _as(points, np.float64, "points")
    radii = _as(radii, np.float64, "radii")
    if hyps.ndim != 2 or hyps.shape[1] != 2:  # as the native twin: no silent reshape
        raise ValueError(f"hyps: expected shape (M, 2), got {hyps.shape}")
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f"points: expected shape (P, 2), got {points.shape}")
    if radii.shape != (len(points),):
        raise ValueError(
            f"radii: expected shape ({len(points)},) to match points, got {radii.shape}"
        )
    _distances(radii)
    out = np.empty(len(hyps), dtype=np.int64)
    for start in range(0, len(hyps), 256):  # chunks bound the (chunk, P) temporaries
        h = hyps[start : start + 256, None, :]
        with np.errstate(invalid="ignore"):
            res = np.abs(np.sqrt(((h - points[None]) ** 2).sum(-1)) - radii[None])
            out[start : start + 256] = (res < threshold).sum(1)
    return out


def _cost(h: np.ndarray, points: np.ndarray, radii: np.ndarray) -> float:
    return float(((np.linalg.norm(h - points, axis=1) - radii) ** 2).sum())


def _normal_equations(
    h: np.ndarray, points: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    diff = h - points
    d = np.linalg.norm(diff, axis=1)
    keep = d >= 1e-12
    j = diff[keep] / d[keep, None]
    return j.T @ j, j.T @ (d[keep] - radii[keep])


def refine(
    start: np.ndarray, points: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on Σ(||h - p|| - D_p)² over inlier voters, from ``start``.

    Returns:
        (point (2,), covariance (2, 2)) with covariance σ²(JᵀJ)⁻¹; the start and an infinite
        covariance when fewer than 3 inliers or they leave a direction unconstrained.
    """
    start = np.asarray(start, dtype=np.float64)
    undetermined = np.full((2, 2), np.inf)
    if len(points) < 3 or not np.all(np.isfinite(start)):
        return start, undetermined
    h, c = start.copy(), _cost(start, points, radii)
    for _ in range(20):
        jtj, jtr = _normal_equations(h, points, radii)
        if abs(np.linalg.det(jtj)) == 0.0:
            break
        step = -np.linalg.solve(jtj, jtr)
        t, accepted = 1.0, False
        while t > 1e-4:
            cand = h + t * step
            cc = _cost(cand, points, radii)
            if cc <= c:
                h, c, accepted = cand, cc, True
                break
            t *= 0.5
        if not accepted or np.linalg.norm(step) * t < 1e-10:
            break
    jtj, _ = _normal_equations(h, points, radii)
    eig = np.linalg.eigvalsh(jtj)
    if eig.min() <= 1e-9 * max(eig.max(), 1e-300):
        return start, undetermined
    return h, np.linalg.inv(jtj) * (c / (len(points) - 2))


#: Band, in thresholds, of the second refinement round (as ``SECOND_ROUND_BAND`` in refine.rs).
SECOND_ROUND_BAND = 2.0


def refine_winner(
    winner: np.ndarray, points: np.ndarray, radii: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton on the winner's inliers, then again on the voters within
    ``SECOND_ROUND_BAND`` thresholds of the refined point (removes the bias of selecting inliers
    around an estimate that is itself off)."""

    def within(h, band):
        return np.abs(np.linalg.norm(h - points, axis=1) - radii) < band

    sel = within(winner, threshold)
    p1, c1 = refine(winner, points[sel], radii[sel])
    if np.isinf(c1[0, 0]):
        return p1, c1
    sel = within(p1, SECOND_ROUND_BAND * threshold)
    p2, c2 = refine(p1, points[sel], radii[sel])
    return (p1, c1) if np.isinf(c2[0, 0]) else (p2, c2)


#: Scale of the log refinement's Cauchy weights, in log units (as ``LOG_SCALE`` in refine.rs).
LOG_SCALE = 0.1


#: The log refinement stops when a step moves the point by less than this (px), as in refine.rs.
LOG_STEP_TOLERANCE = 1e-5

#: At most this many reweighted steps (as ``LOG_MAX_ITERATIONS`` in refine.rs).
LOG_MAX_ITERATIONS = 12

#: Its line search halves a step at most four times (as ``LOG_MIN_STEP`` in refine.rs).
LOG_MIN_STEP = 0.05


def _log_pass(h, points, ln_d):
    """Cauchy cost, Σ w J Jᵀ, Σ w J r, Σ w and Σ w r² at h (one pass; voters at h and with D <= 0,
    ``ln_d`` NaN, left out)."""
    diff = h - points
    n2 = (diff * diff).sum(1)
    keep = (n2 >= 1e-24) & ~np.isnan(ln_d)
    diff, n2 = diff[keep], n2[keep]
    r = 0.5 * np.log(n2) - ln_d[keep]
    u2 = (r / LOG_SCALE) ** 2
    w = 1.0 / (1.0 + u2)
    j = diff / n2[:, None]
    return (
        float(np.log1p(u2).sum()),
        (j * w[:, None]).T @ j,
        (j * w[:, None]).T @ r,
        float(w.sum()),
        float((w * r * r).sum()),
    )


def refine_log(
    start: np.ndarray, points: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Iteratively reweighted Gauss-Newton on the log residuals ln||h - p|| - ln D_p over all
    voters, Cauchy weights of scale :data:`LOG_SCALE`, from ``start`` (``refine="log"``).

    Returns:
        (point (2,), covariance (2, 2)), the covariance σ²(JᵀWJ)⁻¹ with σ² = Σwr² / (Σw - 2); the
        start and an infinite covariance when the voters do not pin the point down.
    """
    start = np.asarray(start, dtype=np.float64)
    undetermined = np.full((2, 2), np.inf)
    if len(points) < 3 or not np.all(np.isfinite(start)):
        return start, undetermined
    ln_d = np.full(len(radii), np.nan)  # no logarithm for D <= 0: those voters are left out
    ln_d[radii > 0] = np.log(radii[radii > 0])
    h = start.copy()
    cost, jtj, jtr, sw, swr2 = _log_pass(h, points, ln_d)
    for _ in range(LOG_MAX_ITERATIONS):
        if abs(np.linalg.det(jtj)) == 0.0:
            break
        step = -np.linalg.solve(jtj, jtr)
        t, accepted = 1.0, False
        while t > LOG_MIN_STEP:
            cand = h + t * step
            there = _log_pass(cand, points, ln_d)
            if there[0] <= cost:
                h, (cost, jtj, jtr, sw, swr2), accepted = cand, there, True
                break
            t *= 0.5
        if not accepted or np.linalg.norm(step) * t < LOG_STEP_TOLERANCE:
            break
    eig = np.linalg.eigvalsh(jtj)
    if sw <= 2.0 or eig.min() <= 1e-9 * max(eig.max(), 1e-300):
        return start, undetermined
    return h, np.linalg.inv(jtj) * (swr2 / (sw - 2.0))


def refine_voted(
    winner: np.ndarray,
    points: np.ndarray,
    radii: np.ndarray,
    threshold: float,
    refinement: str,
) -> tuple[np.ndarray, np.ndarray]:
    """The vote's refinement ``refinement`` ("distance" or "log") of a winner."""
    if refinement == "log":
        return refine_log(winner, points, radii)
    return refine_winner(winner, points, radii, threshold)


def inlier_sq_residuals(
    hyps: np.ndarray, points: np.ndarray, radii: np.ndarray, threshold: float
) -> np.ndarray:
    """(M,) Σ (||h - p|| - D_p)² over the inliers of each hypothesis."""
    d = np.linalg.norm(hyps[:, None, :] - points[None], axis=-1)
    res = d - radii[None]
    return np.where(np.abs(res) < threshold, res * res, 0.0).sum(1)


def select_winner(
    scores: np.ndarray, hyps: np.ndarray, points: np.ndarray, radii: np.ndarray, threshold: float
) -> int:
    """Index of the winner: most inliers; among equally many, least Σ residual² over its inliers;
    then the lowest index."""
    top = scores.max()
    tied = np.flatnonzero(scores == top)
    if len(tied) == 1 or top == 0:
        return int(tied[0])
    fits = inlier_sq_residuals(hyps[tied], points, radii, threshold)
    return int(tied[np.argmin(fits)])  # argmin: first minimum


#: Preemptive scoring (as in preemptive.rs): hypotheses left when the halving stops.
FINAL_SURVIVORS = 48
#: ... and the first block's survivors: 1 in this many (later blocks keep half).
FIRST_KEEP_ONE_IN = 4


def stride_order(n: int) -> np.ndarray:
    """The preemptive vote's order of n voters: i -> (i * s) mod n, s ~ 0.618 n coprime to n."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    s = max(1, (n * 0x9E3779B97F4A7C15) >> 64)
    while math.gcd(s, n) != 1:
        s += 1
    return (np.arange(n, dtype=object) * s % n).astype(np.int64)


def preemptive_winner(
    hyps: np.ndarray, points: np.ndarray, radii: np.ndarray, threshold: float
) -> tuple[int, int]:
    """Nistér's preemptive scoring over voters already in :func:`stride_order`: blocks of
    max(64, ceil(N / 32)) voters rounded up to a multiple of 16 (the f32 kernel's SIMD step),
    the first one half as long (rounded up to 16); the best quarter (by partial count, then
    index) survives the first block and the better half each later one, until 48 are left;
    :func:`select_winner` picks among those on every voter.

    Returns:
        (index of the winner, its inlier count on all voters).
    """
    n = len(points)
    block = -(-max(64, -(-n // 32)) // 16) * 16
    first_block = -(-(block // 2) // 16) * 16
    survivors = np.arange(len(hyps))
    partial = np.zeros(len(hyps), dtype=np.int64)
    start, first = 0, True
    while len(survivors) > FINAL_SURVIVORS and start < n:
        end = min(start + (first_block if first else block), n)
        partial[survivors] += score(hyps[survivors], points[start:end], radii[start:end], threshold)
        one_in = FIRST_KEEP_ONE_IN if first else 2
        keep = max(FINAL_SURVIVORS, -(-len(survivors) // one_in))
        order = np.lexsort((survivors, -partial[survivors]))  # count desc, then index
        survivors = np.sort(survivors[order[:keep]])
        start, first = end, False
    last = hyps[survivors]
    full = score(last, points, radii, threshold)
    j = select_winner(full, last, points, radii, threshold)
    return int(survivors[j]), int(full[j])


def _vote_one(field: np.ndarray, object_pixels: np.ndarray, task: int, inp: _VoteInputs):
    width = field.shape[1]
    flat = field.reshape(-1).astype(np.float64)
    cand = object_pixels
    if inp.max_distance is not None:
        cand = cand[flat[cand] < inp.max_distance]
    voters = sampling.sample_voters(cand, inp.n_voters, inp.seed, task)
    n = len(voters)
    if n < 3:
        return np.full(2, np.nan), 0, n, np.full((2, 2), np.nan)
    points = np.stack([voters % width, voters // width], axis=1).astype(np.float64)
    radii = flat[voters]
    trip = sampling.sample_triplets(n, inp.n_triplets, inp.seed, task)
    hyps = hypotheses(points, radii, trip)
    if inp.strategy == "preemptive":
        order = stride_order(n)
        best, best_score = preemptive_winner(hyps, points[order], radii[order], inp.threshold)
    else:
        scores = score(hyps, points, radii, inp.threshold)
        best = select_winner(scores, hyps, points, radii, inp.threshold)
        best_score = int(scores[best])
    winner = hyps[best]
    cov = None
    if inp.refine:
        winner, cov = refine_voted(winner, points, radii, inp.threshold, inp.refine)
    return winner, best_score, n, cov


def vote(kdf, mask, **kwargs) -> VoteResult:
    """The whole vote in NumPy; same arguments and result as :func:`kdfvote.vote`."""
    inp = prepare_inputs(kdf, mask, check_values=True, **kwargs)
    b, k, _, _ = inp.kdf.shape
    kps = np.empty((b, k, 2))
    scores = np.zeros((b, k), dtype=np.int64)
    counts = np.zeros((b, k), dtype=np.int64)
    cov = np.empty((b, k, 2, 2)) if inp.refine else None
    for bi in range(b):
        obj = np.flatnonzero(inp.mask[bi])
        for ki in range(k):
            p, s, n, c = _vote_one(inp.kdf[bi, ki], obj, bi * k + ki, inp)
            kps[bi, ki], scores[bi, ki], counts[bi, ki] = p, s, n
            if cov is not None:
                cov[bi, ki] = c
    return inp.result(kps, scores, counts, cov)
