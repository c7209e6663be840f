"""External disturbances ``d(t) >= 0`` of size q.

Presets carry a closed form that the discretisation integrates exactly: on each smooth piece
between :meth:`Disturbance.breakpoints` the signal is ``alpha + beta sin(w t) + gamma cos(w t)``
(see :meth:`Disturbance.coefficients`). A user callable has no closed form and is integrated by
Gauss--Legendre quadrature (see :mod:`posc_env.discretisation`).

====================  ==========================================  ==========================
preset                signal                                      spec
====================  ==========================================  ==========================
``"none"``            ``d = 0``                                   ``{"kind": "none"}``
``"abs_sin"``         ``d = |a sin(w t)|`` on every component     ``{"kind": "abs_sin",
                      (the paper: a = 1, w = 0.01)                "amplitude": a,
                                                                  "frequency": w}``
``"step"``            ``d = before`` for ``t < time``,             ``{"kind": "step",
                      ``value`` after                             "time", "value", "before"}``
callable              ``d = f(t)``, checked for shape and sign    (Python only)
====================  ==========================================  ==========================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .errors import ValidationError
from .validation import (
    Array,
    as_vector,
    check_nonnegative,
    check_positive_scalar,
    check_real_scalar,
)

Coefficients = tuple[Array, Array, Array]


class Disturbance:
    """Base class. ``d(t)`` is ``self(t)``, an array of shape (q,)."""

    q: int
    #: Angular frequency of the harmonic part of the closed form (0 when there is none).
    omega: float = 0.0
    #: True when the closed form below is available (exact discretisation).
    exact: bool = True

    def __call__(self, t: float) -> Array:
        a, b, c = self.coefficients(t, t)
        return a + b * math.sin(self.omega * t) + c * math.cos(self.omega * t)

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        """Times in the open interval (t0, t1) where the closed form changes."""
        return []

    def coefficients(self, t0: float, t1: float) -> Coefficients:
        """``(alpha, beta, gamma)`` of the closed form on a breakpoint-free piece ``[t0, t1]``."""
        raise NotImplementedError

    @property
    def is_zero(self) -> bool:
        return False

    def spec(self) -> dict[str, Any]:
        raise NotImplementedError


class NoDisturbance(Disturbance):
    """``d(t) = 0``."""

    def __init__(self, q: int) -> None:
        self.q = q
        self._zero = np.zeros(q)
        self._zero.setflags(write=False)

    def __call__(self, t: float) -> Array:
        return self._zero

    def coefficients(self, t0: float, t1: float) -> Coefficients:
        return self._zero, self._zero, self._zero

    @property
    def is_zero(self) -> bool:
        return True

    def spec(self) -> dict[str, Any]:
        return {"kind": "none"}


class AbsSin(Disturbance):
    """``d(t) = |a sin(omega t)|`` on every component (the paper: a = 1, omega = 0.01)."""

    def __init__(
        self, q: int, amplitude: float = 1.0, frequency: float = 0.01, where: str = "disturbance"
    ) -> None:
        self.q = q
        self.amplitude = abs(check_real_scalar(amplitude, "amplitude", where))
        self.omega = check_positive_scalar(frequency, "frequency", where)
        self._ones = np.ones(q)
        self._zero = np.zeros(q)

    def __call__(self, t: float) -> Array:
        return self._ones * abs(self.amplitude * math.sin(self.omega * t))

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        half = math.pi / self.omega
        k = math.floor(t0 / half) + 1
        out = []
        while k * half < t1:
            if k * half > t0:
                out.append(k * half)
            k += 1
        return out

    def coefficients(self, t0: float, t1: float) -> Coefficients:
        mid = 0.5 * (t0 + t1)
        sign = 1.0 if math.sin(self.omega * mid) >= 0 else -1.0
        return self._zero, self._ones * (sign * self.amplitude), self._zero

    def spec(self) -> dict[str, Any]:
        return {"kind": "abs_sin", "amplitude": self.amplitude, "frequency": self.omega}


class Step(Disturbance):
    """``d(t) = before`` for ``t < time`` and ``value`` from ``time`` on."""

    def __init__(
        self,
        q: int,
        value: Any = 1.0,
        time: float = 0.0,
        before: Any = 0.0,
        where: str = "disturbance",
    ) -> None:
        self.q = q
        self.value = _level(value, "value", q, where)
        self.before = _level(before, "before", q, where)
        self.time = check_positive_scalar(time, "time", where, allow_zero=True)
        self._zero = np.zeros(q)

    def breakpoints(self, t0: float, t1: float) -> list[float]:
        return [self.time] if t0 < self.time < t1 else []

    def coefficients(self, t0: float, t1: float) -> Coefficients:
        level = self.value if 0.5 * (t0 + t1) >= self.time or t0 >= self.time else self.before
        return level, self._zero, self._zero

    def __call__(self, t: float) -> Array:
        return (self.value if t >= self.time else self.before).copy()

    def spec(self) -> dict[str, Any]:
        return {
            "kind": "step",
            "time": self.time,
            "value": self.value.tolist(),
            "before": self.before.tolist(),
        }


class CallableDisturbance(Disturbance):
    """A user function ``f(t) -> (q,)`` with nonnegative values, checked on every call."""

    exact = False

    def __init__(self, q: int, func: Callable[[float], Any], where: str = "disturbance") -> None:
        self.q = q
        self.func = func
        self.where = where
        self(0.0)  # check shape and sign at construction

    def __call__(self, t: float) -> Array:
        try:
            raw = self.func(t)
        except Exception as exc:
            raise ValidationError(
                f"{self.where}: the disturbance function failed at t = {t:g}: {exc!r}"
            ) from exc
        d = as_vector(raw, f"d(t={t:g})", self.where, size=self.q)
        check_nonnegative(d, f"d(t={t:g})", self.where)
        return d

    def spec(self) -> dict[str, Any]:
        raise ValidationError(f"{self.where}: a callable disturbance cannot be written as data")


def make_disturbance(spec: Any, q: int, where: str = "disturbance") -> Disturbance:
    """Build a disturbance from a preset name, a spec mapping, a callable or an instance."""
    if isinstance(spec, Disturbance):
        if spec.q != q:
            raise ValidationError(
                f"{where}: the disturbance has size {spec.q}; expected q = {q} (the columns of D)"
            )
        return spec
    if spec is None:
        return NoDisturbance(q)
    if isinstance(spec, str):
        spec = {"kind": spec}
    if callable(spec) and not isinstance(spec, dict):
        return CallableDisturbance(q, spec, where)
    if not isinstance(spec, dict):
        raise ValidationError(
            f"{where} must be 'none', 'abs_sin', 'step', a mapping with a 'kind', or a callable; "
            f"found {spec!r}"
        )
    kind = spec.get("kind")
    fields = {
        "none": set(),
        "abs_sin": {"amplitude", "frequency"},
        "step": {"value", "time", "before"},
    }
    if kind not in fields:
        raise ValidationError(
            f"{where}.kind must be one of 'none', 'abs_sin', 'step'; found {kind!r}"
        )
    unknown = set(spec) - fields[kind] - {"kind"}
    if unknown:
        raise ValidationError(f"{where}: unknown field(s) {sorted(unknown)} for kind {kind!r}")
    args = {k: v for k, v in spec.items() if k != "kind"}
    if kind == "none":
        return NoDisturbance(q)
    if kind == "abs_sin":
        return AbsSin(q, where=where, **args)
    return Step(q, where=where, **args)


def _level(value: Any, name: str, q: int, where: str) -> Array:
    arr = np.asarray(value, dtype=float) if _num_or_seq(value) else value
    vec = as_vector(np.broadcast_to(arr, (q,)) if np.ndim(arr) == 0 else arr, name, where, size=q)
    check_nonnegative(vec, name, where)
    return vec


def _num_or_seq(v: Any) -> bool:
    try:
        np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    return True
