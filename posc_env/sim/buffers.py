"""Reuse of large per-step arrays once nothing refers to them any more.

A batched step allocates a few arrays of several hundred kB (the state/feature array, the
observations). Fresh arrays of that size come from new pages, and on small or virtual machines
the page faults cost as much as the step's arithmetic (measured: 330 against 180 us per step
for 1024 copies of the paper scenario). :class:`BufferPool` hands out an array again only when
no other object refers to it -- no returned observation, no view in an ``infos`` dict, no
tensor made from it -- so arrays the caller still holds are never overwritten, and the
common loop (the previous step's results dropped) runs on two or three arrays.
"""

from __future__ import annotations

import functools
import math
import sys
from typing import Any

import numpy as np

__all__ = ["BufferPool"]


def _idle_refcount() -> int:
    """References to a pooled array that nobody else holds, as :meth:`BufferPool.take` counts
    them (the list's own, the indexing temporary, ``getrefcount``'s argument)."""
    bufs = [np.empty(1)]
    return sys.getrefcount(bufs[0])


#: What ``sys.getrefcount(bufs[i])`` reads for an array held only by the pool's list.
_IDLE = _idle_refcount()

#: Smaller arrays are not pooled: they come cheaply from malloc's free lists (this is glibc's
#: default threshold for serving an allocation by a fresh mmap).
POOL_MIN_BYTES = 128 * 1024


class BufferPool:
    """Arrays of one shape and dtype, reused once unreferenced.

    Parameters
    ----------
    shape : tuple of int
    dtype : numpy dtype
    size : int
        Most arrays kept; when all are in use, :meth:`take` returns a fresh array that is not
        kept (the caller's, as ``np.empty``'s). Arrays under ``POOL_MIN_BYTES`` are never
        kept: :meth:`take` is then ``np.empty``.

    Notes
    -----
    A numpy view keeps its base array referenced (``view.base``), and so do the objects that
    share its memory (``memoryview``, ``torch.from_numpy``), so an array is free exactly when
    its reference count is the pool's own. Reused arrays hold stale values, like ``np.empty``.
    """

    def __init__(self, shape: tuple[int, ...], dtype: Any = float, size: int = 4) -> None:
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        self.size = size if self.dtype.itemsize * math.prod(self.shape) >= POOL_MIN_BYTES else 0
        self._bufs: list[np.ndarray] = []
        if not self.size:  # nothing pooled: take is np.empty itself (no Python frame)
            self.take = functools.partial(np.empty, self.shape, self.dtype)  # type: ignore[method-assign]

    def take(self) -> np.ndarray:
        """An array of the pool's shape that no one else refers to (contents unspecified)."""
        bufs = self._bufs
        for i in range(len(bufs)):
            if sys.getrefcount(bufs[i]) == _IDLE:
                return bufs[i]
        buf = np.empty(self.shape, self.dtype)
        if len(bufs) < self.size:
            bufs.append(buf)
        return buf

    def __len__(self) -> int:
        """Arrays kept so far."""
        return len(self._bufs)

    def __getstate__(self) -> dict[str, Any]:
        # A copy or a pickle starts with no pooled arrays (their reference counts are this
        # process's); what it returned so far travels with whoever holds it.
        return {**self.__dict__, "_bufs": []}


class FreshBuffers:
    """:class:`BufferPool`'s interface for array libraries whose views do not hold their base
    array (torch: a view keeps the *storage* alive, not the tensor object, so a reference count
    cannot tell a free array): :meth:`take` always returns a fresh array (``size`` is 0).

    Parameters
    ----------
    backend : posc_env.sim.backend.TorchBackend
        What allocates (its ``empty``; a device's caching allocator makes this cheap).
    shape : tuple of int
    dtype : numpy dtype
    """

    size = 0

    def __init__(self, backend: Any, shape: tuple[int, ...], dtype: Any = float) -> None:
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        self._backend = backend

    def take(self) -> Any:
        """A fresh array of the pool's shape (contents unspecified)."""
        return self._backend.empty(self.shape, self.dtype)

    def __len__(self) -> int:
        """Arrays kept: none."""
        return 0
