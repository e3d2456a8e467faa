"""A base for datasets whose items are rendered several at a time."""

from __future__ import annotations

from collections.abc import Iterable, Iterator

from .._checks import is_int


class BatchRenderedDataset:
    """``n`` items; subclasses implement :meth:`items` (render several indices in one parallel
    call); indexing and iteration go through it. Negative indices count from the end."""

    n: int
    #: Items rendered per call while iterating.
    iter_batch: int = 16

    def items(self, indices: Iterable[int]) -> list[dict]:
        raise NotImplementedError

    def __len__(self) -> int:
        return self.n

    def _index(self, i: int) -> int:
        if not is_int(i):
            raise TypeError(f"index: expected an int, got {type(i).__name__}")
        j = int(i) + self.n if i < 0 else int(i)
        if not 0 <= j < self.n:
            raise IndexError(f"index {i} out of range for {self.n} items")
        return j

    def __getitem__(self, i: int) -> dict:
        return self.items([i])[0]

    def __iter__(self) -> Iterator[dict]:
        for start in range(0, self.n, self.iter_batch):
            yield from self.items(range(start, min(start + self.iter_batch, self.n)))
