"""One validating helper per kind of check (python-control's ``_ssmatrix`` / ``_check_shape``).

All helpers take a ``where`` prefix (``"agent_3"``, ``"pattern"``, ``"agents[2]"``) and a
matrix name, and raise :class:`~posc_env.errors.ValidationError` with a message of the form
``"agent_3: B has 3 rows; expected 2 (the order of A)"``.

The type rule for numbers (one rule, applied by every helper here and so by every field)
---------------------------------------------------------------------------------------
- A number is a Python ``int`` or ``float``, a numpy integer or floating scalar, or a 0-d
  numpy array of such a dtype. A matrix or vector is a (nested) list/tuple of numbers or a
  numpy array of an integer or floating dtype.
- **Strings are not numbers**: ``dt="0.1"``, ``x0_range="07"`` or ``A=[["1"]]`` raise
  :class:`~posc_env.errors.InputTypeError` naming the field (files are parsed by YAML/JSON,
  which already turn ``0.1`` into a float; quoting a number there is a mistake to report).
- **Booleans are not numbers**: ``True`` where a number goes (``generator_gain=True``,
  ``B=[[True]]``, an array of dtype bool) raises :class:`~posc_env.errors.InputTypeError`.
- ``None``, mappings, sets and any other object where a number goes: the same error.
- An integer field (:func:`check_integer`) refuses floats too (``count=2.0``), by type.
- A number outside the float range (``10**400``) or not finite raises
  :class:`~posc_env.errors.ValidationError` naming the field (never a raw ``OverflowError``).

:class:`~posc_env.errors.InputTypeError` subclasses both ``ValidationError`` (a ``ValueError``)
and ``TypeError``.
"""

from __future__ import annotations

import difflib
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posc_env.errors import InputTypeError, ValidationError

Array = NDArray[np.float64]

#: Largest finite float64.
FLOAT_MAX = float(np.finfo(np.float64).max)


def _prefix(where: str) -> str:
    return f"{where}: " if where else ""


def is_number(value: Any) -> bool:
    """Whether ``value`` counts as a number under the module's type rule (not its range)."""
    if isinstance(value, np.ndarray):
        return value.ndim == 0 and value.dtype.kind in "iuf"
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def _describe(value: Any) -> str:
    text = repr(value) if not isinstance(value, int) else _int_repr(value)
    text = text if len(text) <= 60 else text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _short(value: Any, limit: int = 40) -> str:
    return short_repr(value, limit)


def short_repr(value: Any, limit: int = 60) -> str:
    """``repr(value)`` on one line, cut to ``limit`` characters (for messages)."""
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def int_text(value: int) -> str:
    """An integer for a message: its digits, or ``an integer of about 10^k`` from 30 digits on
    (``10**400`` would print 401 digits)."""
    digits = abs(value).bit_length() * math.log10(2)
    return str(value) if digits < 30 else f"an integer of about 10^{int(digits)}"


_int_repr = int_text


def _check_leaves(
    value: Any, name: str, where: str, pos: tuple[int, ...], depth: int, what: str
) -> None:
    """Every leaf of a nested list/tuple a number inside the float range (type rule)."""
    if isinstance(value, (list, tuple)) or (isinstance(value, np.ndarray) and value.ndim > 0):
        if len(pos) >= depth:
            raise ValidationError(
                f"{_prefix(where)}{name} must be {_shape_word(depth)}; found more than {depth} "
                "dimension(s)"
            )
        if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
            return
        for k, item in enumerate(value):
            _check_leaves(item, name, where, (*pos, k), depth, what)
        return
    idx = _index(pos) if pos else ""
    if not is_number(value):
        raise InputTypeError(
            f"{_prefix(where)}{name} is not a numeric {what}: {name}{idx} must be a number; "
            f"found {_describe(value)}"
        )
    if isinstance(value, (int, np.integer)) and abs(int(value)) > FLOAT_MAX:
        raise ValidationError(
            f"{_prefix(where)}{name}{idx} = {_int_repr(int(value))} is outside the float range"
        )


def _shape_word(ndim: int) -> str:
    return {0: "a number", 1: "a vector"}.get(ndim, f"{ndim}-D")


def as_array(
    value: Any, name: str, where: str = "", max_ndim: int = 2, what: str = "array"
) -> Array:
    """``value`` as a float64 array, under the module's type rule (no shape or finiteness
    check); at most ``max_ndim`` dimensions. ``what`` names the kind in messages."""
    if isinstance(value, np.ndarray) and value.dtype.kind not in "iufO":
        raise InputTypeError(
            f"{_prefix(where)}{name} is not a numeric {what}: found an array of dtype {value.dtype}"
        )
    _check_leaves(value, name, where, (), max_ndim, what)
    try:
        with np.errstate(over="ignore"):
            arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{_prefix(where)}{name} is not a numeric {what} ({exc})") from None
    if arr.ndim > max_ndim:
        raise ValidationError(
            f"{_prefix(where)}{name} must be {_shape_word(max_ndim)}; found {arr.ndim} dimensions"
        )
    return arr


def as_matrix(value: Any, name: str, where: str = "") -> Array:
    """Return ``value`` as a finite 2-D float64 array (a 1-D input becomes one row)."""
    arr = as_array(value, name, where, max_ndim=2, what="matrix")
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1)
    check_finite(arr, name, where)
    return arr


def as_vector(value: Any, name: str, where: str = "", size: int | None = None) -> Array:
    """Return ``value`` as a finite 1-D float64 array, optionally of a given size."""
    arr = as_array(value, name, where, max_ndim=2, what="vector")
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


def most_in_window(times: Any, width: float) -> int:
    """The most entries of the sorted ``times`` that one half-open interval ``[a, a + width)``
    holds: the most breakpoints (pulse edges, switching instants) one step of ``width`` seconds
    can be cut at. O(n log n), vectorised."""
    t = np.asarray(times, dtype=np.float64).ravel()
    if t.size == 0:
        return 0
    with np.errstate(over="ignore"):
        ends = np.searchsorted(t, t + width, side="left")
    return int((ends - np.arange(t.size)).max())


def check_real_scalar(value: Any, name: str, where: str = "") -> float:
    """A finite real number (type rule of the module docstring)."""
    if not is_number(value):
        raise InputTypeError(f"{_prefix(where)}{name} must be a number; found {_describe(value)}")
    try:
        v = float(value)
    except OverflowError:
        raise ValidationError(
            f"{_prefix(where)}{name} = {_int_repr(int(value))} is outside the float range"
        ) from None
    if not math.isfinite(v):
        raise ValidationError(f"{_prefix(where)}{name} must be finite; found {value!r}")
    return v


def check_integer(
    value: Any,
    name: str,
    where: str = "",
    minimum: int | None = None,
    maximum: int | None = None,
) -> int:
    """A Python or numpy integer (not a bool, float or string), at least ``minimum`` and at most
    ``maximum``."""
    desc = {None: "an integer", 0: "a nonnegative integer", 1: "a positive integer"}.get(
        minimum, f"an integer >= {minimum}"
    )
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InputTypeError(f"{_prefix(where)}{name} must be {desc}; found {_describe(value)}")
    if minimum is not None and value < minimum:
        raise ValidationError(f"{_prefix(where)}{name} must be {desc}; found {int(value)}")
    if maximum is not None and value > maximum:
        limit = maximum if maximum < 10**15 else f"{maximum:.0e}"
        raise ValidationError(
            f"{_prefix(where)}{name} must be at most {limit}; found {_describe(int(value))}"
        )
    return int(value)


def check_choice(value: Any, name: str, choices: tuple[str, ...], where: str = "") -> str:
    """One of a fixed set of strings."""
    if not isinstance(value, str):
        options = ", ".join(repr(c) for c in choices)
        raise InputTypeError(
            f"{_prefix(where)}{name} must be one of {options}; found {_describe(value)}"
        )
    if value not in choices:
        options = ", ".join(repr(c) for c in choices)
        raise ValidationError(f"{_prefix(where)}{name} must be one of {options}; found {value!r}")
    return value


def check_keys(
    mapping: Any,
    allowed: set[str] | frozenset[str],
    where: str,
    required: tuple[str, ...] = (),
    what: str = "",
    context: str = "",
) -> dict[Any, Any]:
    """A mapping whose keys are all in ``allowed`` and include ``required``.

    Unknown keys are named, with the closest allowed key when one is near (a typo: ``c0`` ->
    ``C0``, ``DD`` -> ``D``): ``"pattern: unknown field(s) ['c0'] (did you mean 'C0'?)"``.
    ``what`` describes the expected mapping in the type error, ``context`` follows the list
    of unknown fields (``" for kind 'noise'"``).
    """
    if not isinstance(mapping, dict):
        desc = what or "a mapping"
        raise InputTypeError(f"{where} must be {desc}; found {type(mapping).__name__}")
    unknown = sorted((k for k in mapping if k not in allowed), key=str)
    if unknown:
        names = sorted(allowed)
        hints = []
        for k in unknown[:10]:
            key = str(k)
            near = [] if len(key) > 40 else difflib.get_close_matches(key, names, n=1, cutoff=0.5)
            near = near or [a for a in names if a.lower() == key.lower()]
            if near:
                hints.append(f"{near[0]!r} for {_short(k)}" if len(unknown) > 1 else repr(near[0]))
        hint = f" (did you mean {', '.join(hints)}?)" if hints else ""
        more = f", ... ({len(unknown)} in all)" if len(unknown) > 10 else ""
        listed = "[" + ", ".join(_short(k) for k in unknown[:10]) + more + "]"
        raise ValidationError(
            f"{where}: unknown field(s) {listed}{context}{hint}; allowed: {', '.join(names)}"
        )
    missing = [k for k in required if k not in mapping]
    if missing:
        raise ValidationError(f"{where}: missing field(s) {missing}{context}")
    return mapping


def _index(pos: Any) -> str:
    return "[" + ", ".join(str(int(p)) for p in pos) + "]"
