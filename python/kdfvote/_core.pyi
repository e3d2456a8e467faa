"""Typed stubs for the native module ``kdfvote._core`` (checked with ``mypy.stubtest``)."""

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "VOTE_DEFAULTS",
    "MAX_TRIPLETS",
    "MAX_THREADS",
    "hypotheses",
    "score",
    "vote",
    "default_threads",
    "_after_fork_in_child",
    "direction_vote",
    "rasterize",
]

__version__: str

# VoteParams::default() of the core (n_voters, n_triplets, threshold, seed) and its limits;
# kdfvote.voting.defaults holds the same numbers (tested).
VOTE_DEFAULTS: dict[str, int | float]
MAX_TRIPLETS: int
MAX_THREADS: int

def hypotheses(
    points: npt.ArrayLike,
    radii: npt.ArrayLike,
    triplets: npt.ArrayLike,
) -> npt.NDArray[np.float64]: ...
def score(
    hyps: npt.ArrayLike,
    points: npt.ArrayLike,
    radii: npt.ArrayLike,
    threshold: float,
    *,
    num_threads: int | None = None,
) -> npt.NDArray[np.int64]: ...
def vote(
    kdf: npt.NDArray[np.float32],
    mask: npt.NDArray[np.uint8],
    *,
    n_voters: int,
    n_triplets: int,
    threshold: float,
    max_distance: float | None,
    refine: str,
    seed: int,
    num_threads: int | None,
    strategy: str = "exhaustive",
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    npt.NDArray[np.float64] | None,
]: ...
def direction_vote(
    directions: npt.NDArray[np.float32],
    mask: npt.NDArray[np.uint8],
    *,
    n_voters: int,
    n_hypotheses: int,
    cos_threshold: float,
    seed: int,
    num_threads: int | None,
    refine: bool = False,
) -> tuple[
    npt.NDArray[np.float64],
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    npt.NDArray[np.float64] | None,
]: ...
def default_threads() -> int: ...
def _after_fork_in_child() -> None: ...

# --- renderer ---
# kdfvote.data.render wraps this; see kdfvote_core::render for the conventions.
def rasterize(
    vertices: list[npt.NDArray[np.float64]],
    faces: list[npt.NDArray[np.int64]],
    colors: list[npt.NDArray[np.float32] | None],
    mesh_ids: npt.NDArray[np.int64],
    poses: npt.NDArray[np.float64],
    instance_colors: npt.NDArray[np.float32],
    counts: npt.NDArray[np.int64],
    intrinsics: npt.NDArray[np.float64],
    width: int,
    height: int,
    *,
    light: tuple[float, float, float] | list[float],
    ambient: float,
    near: float,
    cull_backfaces: bool,
    default_color: tuple[float, float, float] | list[float],
    specular: float | None = None,
    shininess: float | None = None,
    num_threads: int | None = None,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32], npt.NDArray[np.int32]]: ...
