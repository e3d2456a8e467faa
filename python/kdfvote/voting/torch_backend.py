"""The vote as batched torch tensor operations: the backend for CUDA tensors.

Voters and triplets are drawn by :mod:`kdfvote.voting.sampling` (so the result matches the native
core for the same seed); hypotheses for all B × K fields are computed at once on the tensors'
device in float64. Every hypothesis is scored in float32 with ``torch.cdist`` (in chunks that
bound memory); the best few per field are rescored in float64, which decides the winner and its
count as the native core does. (On exact fields, where thousands tie on every voter, float32
cannot rank the fits, and the winner may be another hypothesis within ~1e-4 px of the native
one.) Refinement reuses :func:`kdfvote.voting.reference.refine_voted`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from . import sampling
from ._inputs import VoteResult, prepare_inputs
from .reference import COINCIDENT_EPS, refine_voted

#: Elements of the (tasks, hypotheses, voters) residual tensor computed at a time.
_CHUNK_ELEMENTS = 1 << 24


def _intersect(c1, r1, c2, r2):
    d_vec = c2 - c1
    d = torch.linalg.vector_norm(d_vec, dim=-1)
    valid = d >= COINCIDENT_EPS
    d_safe = torch.where(valid, d, torch.ones_like(d))
    ux, uy = d_vec[..., 0] / d_safe, d_vec[..., 1] / d_safe
    a = (d * d + r1 * r1 - r2 * r2) / (2.0 * d_safe)
    h2 = r1 * r1 - a * a
    meet = h2 >= 0
    h = torch.sqrt(torch.clamp(h2, min=0.0))
    bx, by = c1[..., 0] + a * ux, c1[..., 1] + a * uy
    t = torch.where(
        d > r1 + r2,
        0.5 * (d + r1 - r2),
        torch.where(r1 >= r2, 0.5 * (d + r1 + r2), 0.5 * (d - r1 - r2)),
    )
    comp = torch.stack([c1[..., 0] + t * ux, c1[..., 1] + t * uy], -1)
    first = torch.where(meet[..., None], torch.stack([bx - h * uy, by + h * ux], -1), comp)
    second = torch.where(meet[..., None], torch.stack([bx + h * uy, by - h * ux], -1), comp)
    nan = torch.full_like(first, float("nan"))
    return torch.where(valid[..., None], first, nan), torch.where(valid[..., None], second, nan)


def hypotheses(points: torch.Tensor, radii: torch.Tensor, triplets: torch.Tensor) -> torch.Tensor:
    """Batched hypotheses: points (T, P, 2), radii (T, P), triplets (T, N, 3) -> (T, 3N, 2)."""

    def gather(x, idx):
        if x.dim() == 3:
            return torch.gather(x, 1, idx[..., None].expand(-1, -1, 2))
        return torch.gather(x, 1, idx)

    out = []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        ia, ib, ic = triplets[..., a], triplets[..., b], triplets[..., c]
        pa, pb, pc = gather(points, ia), gather(points, ib), gather(points, ic)
        ra, rb, rc = gather(radii, ia), gather(radii, ib), gather(radii, ic)
        first, second = _intersect(pa, ra, pb, rb)
        res1 = (torch.linalg.vector_norm(first - pc, dim=-1) - rc).abs()
        res2 = (torch.linalg.vector_norm(second - pc, dim=-1) - rc).abs()
        out.append(torch.where((res2 < res1)[..., None], second, first))
    return torch.stack(out, 2).reshape(points.shape[0], -1, 2)


def score(hyps, points, radii, valid, threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched inlier counts and Σ residual² over inliers, in float64: hyps (T, M, 2) against
    voters (T, P, 2) with a (T, P) valid mask."""
    t, m, _ = hyps.shape
    chunk = max(1, _CHUNK_ELEMENTS // max(1, t * points.shape[1]))
    counts, fits = [], []
    for s in range(0, m, chunk):
        h = hyps[:, s : s + chunk, None, :]
        res = torch.linalg.vector_norm(h - points[:, None], dim=-1) - radii[:, None]
        inl = (res.abs() < threshold) & valid[:, None]
        counts.append(inl.sum(-1))
        fits.append(torch.where(inl, res * res, torch.zeros_like(res)).sum(-1))
    return torch.cat(counts, 1), torch.cat(fits, 1)


def count_fast(hyps, points, radii, valid, threshold: float) -> torch.Tensor:
    """Inlier counts in float32 with ``torch.cdist``, on coordinates relative to each task's
    voters (float32 stays accurate to ~1e-4 px there): the vote's first pass."""
    origin = points[:, :1, :]
    h = (hyps - origin).float()
    p = (points - origin).float()
    r = radii.float()[:, None]
    padded = not bool(valid.all())
    t, m, _ = hyps.shape
    chunk = max(1, _CHUNK_ELEMENTS // max(1, t * points.shape[1]))
    counts = []
    for s in range(0, m, chunk):
        # Direct differences (not the matrix-product form): as fast here, and accurate.
        res = torch.cdist(h[:, s : s + chunk], p, compute_mode="donot_use_mm_for_euclid_dist")
        res = res.sub_(r).abs_()  # in place: one temporary
        inl = res < threshold
        if padded:
            inl &= valid[:, None]
        counts.append(inl.sum(-1, dtype=torch.int32))  # int32: ~1.5x faster than int64
    return torch.cat(counts, 1)


#: Hypotheses per task that float64 rescoring decides between (the best by the float32 pass).
_FINALISTS = 32


def select(hyps, points, radii, valid, threshold: float):
    """Winner per task (most inliers, then least Σ residual², then lowest index) and its exact
    count: float32 counts rank all hypotheses, float64 decides among the top finalists (the
    lowest indices first among equal float32 counts)."""
    counts = count_fast(hyps, points, radii, valid, threshold)
    m = hyps.shape[1]
    index = torch.arange(m, device=hyps.device, dtype=torch.float64)
    key = counts.double() - index / (m + 1.0)
    cand = torch.topk(key, min(_FINALISTS, m), dim=1).indices  # (T, C)
    ch = torch.gather(hyps, 1, cand[..., None].expand(-1, -1, 2))
    c64, f64 = score(ch, points, radii, valid, threshold)
    top = c64.max(dim=1, keepdim=True).values
    f64 = torch.where(c64 == top, f64, torch.full_like(f64, np.inf))
    best_fit = f64.min(dim=1, keepdim=True).values
    big = torch.full_like(cand, m)
    best = torch.where(f64 == best_fit, cand, big).min(dim=1).values
    return best, top[:, 0]


def vote_torch(kdf: Any, mask: Any, **kwargs) -> VoteResult:
    """``kdfvote.vote`` on torch tensors (any device); same arguments and result."""
    device = kdf.device if isinstance(kdf, torch.Tensor) else torch.device("cpu")
    kdf_cpu = kdf.detach().cpu() if isinstance(kdf, torch.Tensor) else kdf
    mask_cpu = mask.detach().cpu() if isinstance(mask, torch.Tensor) else mask
    inp = prepare_inputs(kdf_cpu, mask_cpu, check_values=True, **kwargs)
    if inp.strategy != "exhaustive":
        raise ValueError(
            f"strategy: the torch backend scores exhaustively only, got {inp.strategy!r}; "
            "use backend='native' (or 'reference') for 'preemptive'"
        )
    b, k, h, w = inp.kdf.shape
    tasks = b * k
    # Sampling (index bookkeeping) on the CPU, identical to the native core.
    voter_idx, counts = [], np.zeros(tasks, dtype=np.int64)
    for bi in range(b):
        obj = np.flatnonzero(inp.mask[bi])
        for ki in range(k):
            cand = obj
            if inp.max_distance is not None:
                cand = obj[inp.kdf[bi, ki].reshape(-1)[obj].astype(np.float64) < inp.max_distance]
            v = sampling.sample_voters(cand, inp.n_voters, inp.seed, bi * k + ki)
            voter_idx.append(v)
            counts[bi * k + ki] = len(v)
    p = max(3, int(counts.max()))
    idx = np.zeros((tasks, p), dtype=np.int64)
    valid = np.zeros((tasks, p), dtype=bool)
    trip = np.zeros((tasks, inp.n_triplets, 3), dtype=np.int64)
    for t, v in enumerate(voter_idx):
        idx[t, : len(v)] = v
        valid[t, : len(v)] = True
        if len(v) >= 3:
            trip[t] = sampling.sample_triplets(len(v), inp.n_triplets, inp.seed, t)
        else:
            trip[t] = [0, 1, 2]

    fields = torch.as_tensor(inp.kdf).to(device).reshape(tasks, -1).double()
    idx_t = torch.as_tensor(idx, device=device)
    valid_t = torch.as_tensor(valid, device=device)
    points = torch.stack([idx_t % w, idx_t // w], -1).double()
    radii = torch.gather(fields, 1, idx_t)
    hyps = hypotheses(points, radii, torch.as_tensor(trip, device=device))
    best, top = select(hyps, points, radii, valid_t, inp.threshold)
    winners = hyps[torch.arange(tasks, device=device), best].cpu().numpy()
    best_scores = top.cpu().numpy().astype(np.int64)

    enough = counts >= 3
    winners[~enough] = np.nan
    best_scores[~enough] = 0
    cov = None
    if inp.refine:
        cov = np.full((tasks, 2, 2), np.nan)
        pts, rad = points.cpu().numpy(), radii.cpu().numpy()
        for t in np.flatnonzero(enough).tolist():
            n = int(counts[t])
            winners[t], cov[t] = refine_voted(
                winners[t], pts[t, :n], rad[t, :n], inp.threshold, inp.refine
            )
        cov = cov.reshape(b, k, 2, 2)
    return inp.result(
        winners.reshape(b, k, 2), best_scores.reshape(b, k), counts.reshape(b, k), cov
    )
