"""One validating helper per kind of check (python-control's ``_ssmatrix`` / ``_check_shape``).

All helpers take a ``where`` prefix (``"agent_3"``, ``"pattern"``, ``"agents[2]"``) and a
matrix name, and raise :class:`~posc_env.errors.ValidationError` with a message of the form
``"agent_3: B has 3 rows; expected 2 (the order of A)"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ValidationError

Array = NDArray[np.float64]


def _prefix(where: str) -> str:
    return f"{where}: " if where else ""


def as_matrix(value: Any, name: str, where: str = "") -> Array:
    """Return ``value`` as a finite 2-D float64 array (a 1-D input becomes one row)."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{_prefix(where)}{name} is not a numeric matrix ({exc})") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1)
    elif arr.ndim != 2:
        raise ValidationError(f"{_prefix(where)}{name} must be 2-D; found {arr.ndim} dimensions")
    check_finite(arr, name, where)
    return arr


def as_vector(value: Any, name: str, where: str = "", size: int | None = None) -> Array:
    """Return ``value`` as a finite 1-D float64 array, optionally of a given size."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{_prefix(where)}{name} is not a numeric vector ({exc})") from None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ValidationError(f"{_prefix(where)}{name} must be a vector; found shape {arr.shape}")
    if size is not None and arr.shape[0] != size:
        raise ValidationError(f"{_prefix(where)}{name} has {arr.shape[0]} entries; expected {size}")
    check_finite(arr, name, where)
    return arr


def check_finite(arr: Array, name: str, where: str = "") -> None:
    """Reject NaN and infinite entries, naming the first one."""
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = _index(np.argwhere(bad)[0])
        raise ValidationError(
            f"{_prefix(where)}{name}{idx} = {arr[tuple(np.argwhere(bad)[0])]} is not finite"
        )


def check_shape(
    arr: Array,
    name: str,
    shape: tuple[int | None, int | None],
    where: str = "",
    why: tuple[str, str] = ("", ""),
) -> None:
    """Check rows/columns; ``None`` leaves a dimension free. ``why`` explains each expectation."""
    for axis, (word, expected) in enumerate(zip(("rows", "columns"), shape, strict=True)):
        if expected is not None and arr.shape[axis] != expected:
            reason = f" ({why[axis]})" if why[axis] else ""
            raise ValidationError(
                f"{_prefix(where)}{name} has {arr.shape[axis]} {word}; expected {expected}{reason}"
            )


def check_nonnegative(arr: Array, name: str, where: str = "") -> None:
    """Every entry >= 0; names the most negative one."""
    if arr.size and arr.min() < 0:
        pos = np.unravel_index(np.argmin(arr), arr.shape)
        raise ValidationError(
            f"{_prefix(where)}{name} must be nonnegative; "
            f"{name}{_index(pos)} = {arr[pos]:g} is negative"
        )


#: Largest magnitude accepted for initial values (states, generator states): observations are
#: float32 (max 3.4e38), and an initial 1e308 became an infinite observation (found by fuzzing).
MAX_INITIAL = 1e30


def check_initial(arr: Array, name: str, where: str = "") -> None:
    """Entries nonnegative and at most :data:`MAX_INITIAL` (names the offending entry)."""
    check_nonnegative(arr, name, where)
    if arr.size and arr.max() > MAX_INITIAL:
        pos = np.unravel_index(np.argmax(arr), arr.shape)
        raise ValidationError(
            f"{_prefix(where)}{name}{_index(pos)} = {arr[pos]:g} exceeds {MAX_INITIAL:g}, the "
            "largest initial value accepted (observations are float32)"
        )


def check_metzler(arr: Array, name: str, where: str = "") -> None:
    """Square with nonnegative off-diagonal entries; names the most negative off-diagonal one."""
    if arr.shape[0] != arr.shape[1]:
        raise ValidationError(
            f"{_prefix(where)}{name} must be square; found shape {arr.shape[0]}x{arr.shape[1]}"
        )
    off = arr - np.diag(np.diag(arr))
    if off.size and off.min() < 0:
        pos = np.unravel_index(np.argmin(off), off.shape)
        raise ValidationError(
            f"{_prefix(where)}{name} must be Metzler; "
            f"{name}{_index(pos)} = {arr[pos]:g} is negative"
        )


def check_positive_scalar(
    value: Any, name: str, where: str = "", allow_zero: bool = False
) -> float:
    """A finite real number > 0 (or >= 0)."""
    v = check_real_scalar(value, name, where)
    if v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValidationError(f"{_prefix(where)}{name} must be finite and {bound}; found {value!r}")
    return v


#: Shortest time scale (s) a period, dwell time, pulse width or hold time may have: anything
#: shorter would need more than 10^6 schedule entries or integration pieces per simulated second
#: (fuzzing found that a period of 1e-300 s made the schedule grow until memory ran out).
MIN_TIME_SCALE = 1e-6


def check_time_scale(value: Any, name: str, where: str = "") -> float:
    """A finite duration of at least :data:`MIN_TIME_SCALE` seconds."""
    v = check_positive_scalar(value, name, where)
    if v < MIN_TIME_SCALE:
        raise ValidationError(
            f"{_prefix(where)}{name} = {v:g} is shorter than {MIN_TIME_SCALE:g} s, the shortest "
            "time scale the simulation resolves"
        )
    return v


def check_real_scalar(value: Any, name: str, where: str = "") -> float:
    """A finite real number."""
    if isinstance(value, bool):
        raise ValidationError(f"{_prefix(where)}{name} must be a number; found {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValidationError(f"{_prefix(where)}{name} must be a number; found {value!r}") from None
    if not np.isfinite(v):
        raise ValidationError(f"{_prefix(where)}{name} must be finite; found {value!r}")
    return v


def check_choice(value: Any, name: str, choices: tuple[str, ...], where: str = "") -> str:
    """One of a fixed set of strings."""
    if not isinstance(value, str) or value not in choices:
        options = ", ".join(repr(c) for c in choices)
        raise ValidationError(f"{_prefix(where)}{name} must be one of {options}; found {value!r}")
    return value


def _index(pos: Any) -> str:
    return "[" + ", ".join(str(int(p)) for p in pos) + "]"
