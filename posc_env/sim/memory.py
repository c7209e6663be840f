"""How much memory a batch of copies needs, estimated before anything is allocated.

``vector_env(num_envs=10**8)`` used to fail with a bare ``MemoryError`` part-way through
construction, and ``10**30`` with an ``OverflowError`` from numpy. :func:`check_copies` now
refuses such a batch at construction with the estimate in the message.

The estimate (:func:`bytes_per_copy`) counts what the simulator holds for each copy: the
state/feature array ``Z`` and the two more the step's buffer pool keeps
(:mod:`posc_env.sim.buffers`), the staging rows and three observation arrays in the
observation dtype, and the per-agent arrays of a step (rewards, violations, clip flags, the
agent minima, the infos' outputs and errors). Measured: 200,000 copies of the paper scenario
raise the peak resident memory by 3.6 kB a copy over reset and five steps, against 4.2 kB
estimated; the caller's own copies of the results come on top.

The limit (:data:`MEMORY_FRACTION`): at most half of the memory the process can have -- the
machine's physical memory, or the cgroup's limit where one is set (containers), whichever is
smaller; for a torch backend on an accelerator, half of that device's memory. Where neither can
be read, :data:`FALLBACK_BYTES` stands in.
"""

from __future__ import annotations

import math
import os
from typing import Any

from posc_env.errors import ValidationError
from posc_env.validation import int_text

__all__ = ["FALLBACK_BYTES", "MEMORY_FRACTION", "bytes_per_copy", "check_copies", "memory_limit"]

#: The share of the available memory one batch of copies may take.
MEMORY_FRACTION = 0.5
#: The memory assumed where the machine's cannot be read (bytes).
FALLBACK_BYTES = 16 * 2**30


def bytes_per_copy(
    S: int, M: int, N: int, n0: int, l: int, q: int, obs_entries: int, itemsize: int
) -> int:
    """Bytes the simulator holds per copy (see the module docstring).

    Parameters
    ----------
    S, M : int
        Stacked state and input sizes (sums of n_i and m_i).
    N, n0, l, q : int
        Agents, pattern order, output size, disturbance size.
    obs_entries : int
        Observation entries of one copy (``N * obs_dim`` padded, the sum of sizes otherwise).
    itemsize : int
        Bytes of one observation entry (4 for float32).
    """
    rows = S + M + 2 * n0 * N + 4 * N * l + n0 + l  # Z: x, u, w, C0 w, y, nb, e, x0, y0
    per_step = 8 * N + n0 * N + 2 * N * l + 2 * q + 4  # rewards, minima, infos, counters
    return 8 * (3 * rows + per_step) + itemsize * (rows + N + 1 + 3 * obs_entries)


def _machine_bytes() -> int:
    """Physical memory, or the cgroup's limit if lower; 0 if unknown."""
    total = 0
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        total = 0
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path, encoding="ascii") as f:
                text = f.read(64).strip()
        except OSError:
            continue
        if text.isdigit() and 0 < int(text) < (total or math.inf):
            total = int(text)
    return max(total, 0)


def memory_limit(backend: Any = None) -> tuple[int, str]:
    """The most bytes one batch may take, and where that memory is (for the message)."""
    device = getattr(backend, "device", None)
    if device is not None and getattr(device, "type", "cpu") == "cuda":
        import torch

        total = torch.cuda.get_device_properties(device).total_memory
        return int(total * MEMORY_FRACTION), f"half of {device}'s memory ({_size(total)})"
    total = _machine_bytes()
    if not total:
        total = FALLBACK_BYTES
        return int(
            total * MEMORY_FRACTION
        ), f"half of {_size(total)} (this machine's memory is unknown)"
    return int(total * MEMORY_FRACTION), f"half of this machine's memory ({_size(total)})"


def check_copies(num_envs: int, per_copy: int, backend: Any = None) -> None:
    """Refuse ``num_envs`` copies of ``per_copy`` bytes each beyond :func:`memory_limit`.

    Raises
    ------
    ValidationError
        The estimate exceeds the limit; the message gives both.
    """
    need = int(num_envs) * int(per_copy)  # Python ints: no overflow at 10**30
    limit, where = memory_limit(backend)
    if need > limit:
        most = max(limit // max(per_copy, 1), 1)
        raise ValidationError(
            f"num_envs = {int_text(num_envs)} would need about {_size(need)} ({_size(per_copy)} "
            f"per copy of this scenario); the limit is {_size(limit)}, {where}: use at most "
            f"about {int_text(most)} copies"
        )


def _size(n: int) -> str:
    """Bytes in binary units (``3.7 KiB``, ``381 GiB``); powers of ten beyond 10^18."""
    if n >= 10**18:
        return f"10^{len(str(int(n))) - 1} bytes"
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{int(n)} bytes"
