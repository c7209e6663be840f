"""Checks whose verdict cannot flip with rounding: exact rational arithmetic on float data.

A certificate computed with numpy (``eigvalsh``, ``eigvals``, ``solve``) inherits the rounding
of the BLAS kernel that happens to load: the same data can pass on one CPU and fail on the next.
The checks here take the float64 matrices as the exact rational numbers they are
(:class:`fractions.Fraction` converts a float without error) and decide every inequality in
exact arithmetic, so the verdict is a theorem about those matrices and the same on every
machine. Floats enter only as *candidates* (a Lyapunov vector, a bound), which the exact check
then accepts or refuses.

Why :mod:`fractions` and not an interval or ball library (python-flint's arb, mpmath's ``iv``):
the matrices checked here are small (one agent type's loop: a few dozen rows at most), exact
arithmetic has no error bound to get wrong, it is in the standard library, and it needs no
outward rounding of its own. The price is speed: an LDL^T of a 20 x 20 matrix takes tens of
milliseconds, against microseconds in numpy, which a design (run once) can afford.

What is exact and what is not: the checks are exact *for the float64 matrices given*, e.g. the
``Ad = e^{A h}`` that :func:`posc_env.model.discretisation.zoh` returns, which is also what the
env steps with. The distance from those matrices to the mathematical ``e^{A h}`` (a few units
of the last place) is not part of the verdict; the designs leave slack far above it
(:mod:`posc_env.control.sampled`).

Tools
-----
* :func:`rational` converts an array to an object array of Fractions.
* :func:`is_positive_definite` decides ``S > 0`` for a symmetric rational matrix by an exact
  LDL^T (all pivots positive).
* :func:`linear_lyapunov` finds and proves a linear Lyapunov vector of a nonnegative (discrete:
  ``v > 0, M v < v``) or Metzler (continuous: ``v > 0, M v < 0``) matrix: the standard,
  necessary and sufficient certificate of Schur / Hurwitz stability for such matrices.
* :func:`steady_gain_upper` bounds the ℓ2 / L2 gain ``||C (I - M)^{-1} N||_2`` (discrete) or
  ``||-C M^{-1} N||_2`` (continuous) of a positive system from above, with a proof: for
  positive systems this gain at ``z = 1`` (``s = 0``) is the H-infinity norm (Rantzer 2015;
  Tanaka & Langbort 2011).
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np

from posc_env.validation import Array

#: Relative enlargements tried for a candidate bound before a check gives up.
_STEPS = (0.0, 1e-12, 1e-10, 1e-8, 1e-6)


def rational(a: Any) -> np.ndarray:
    """``a`` as an object array of :class:`~fractions.Fraction` (exact: every float is one)."""
    arr = np.asarray(a)
    if arr.dtype == object:
        return np.vectorize(Fraction, otypes=[object])(arr) if arr.size else arr.copy()
    flat = [Fraction(float(v)) for v in np.asarray(arr, dtype=float).ravel()]
    out = np.empty(arr.shape, dtype=object)
    out.ravel()[:] = flat if flat else []
    return out


def zeros(shape: tuple[int, ...]) -> np.ndarray:
    """An object array of ``Fraction(0)`` (exact zero blocks for :func:`numpy.block`)."""
    out = np.empty(shape, dtype=object)
    out.fill(Fraction(0))
    return out


def eye(k: int) -> np.ndarray:
    """The ``k x k`` identity as Fractions."""
    out = zeros((k, k))
    for i in range(k):
        out[i, i] = Fraction(1)
    return out


def is_positive_definite(S: Any) -> bool:
    """Whether the symmetric matrix ``S`` (rationals, or floats taken exactly) is positive definite.

    Exact symmetric Gaussian elimination (LDL^T without pivoting): ``S > 0`` iff every pivot is
    positive (Sylvester's criterion). A non-symmetric ``S`` is refused (False).
    """
    A = [list(row) for row in rational(S)]
    k = len(A)
    for i in range(k):
        for j in range(i + 1, k):
            if A[i][j] != A[j][i]:
                return False
    for i in range(k):
        piv = A[i][i]
        if piv <= 0:
            return False
        row = A[i]
        for r in range(i + 1, k):
            f = A[r][i] / piv
            if f:
                Ar = A[r]
                for c in range(i + 1, k):
                    if row[c]:
                        Ar[c] -= f * row[c]
    return True


def is_negative_definite(S: Any) -> bool:
    """Whether ``S`` is negative definite (:func:`is_positive_definite` of ``-S``)."""
    return is_positive_definite(-rational(S))


def _matvec(M: np.ndarray, v: list[Fraction]) -> list[Fraction]:
    return [sum((m * x for m, x in zip(row, v, strict=True) if m), Fraction(0)) for row in M]


def linear_lyapunov(M: Any, discrete: bool = True) -> Array | None:
    """A proven linear Lyapunov vector of a nonnegative (Metzler) matrix, or None.

    Discrete (``M >= 0``): ``v > 0`` with ``M v < v`` entrywise proves ``M`` Schur; continuous
    (``M`` Metzler): ``v > 0`` with ``M v < 0`` proves it Hurwitz. Both are also necessary, so
    None means the matrix is not stable or lies within rounding of the boundary. The candidate
    ``v = (I - M)^{-1} 1`` (``-M^{-1} 1``) is computed in floats and checked exactly.

    Returns
    -------
    (k,) ndarray or None
        The proven vector (floats, exact as given to the check).
    """
    Mf = np.asarray(M, dtype=float)
    k = Mf.shape[0]
    if k == 0:
        return np.zeros(0)
    G = np.eye(k) - Mf if discrete else -Mf
    try:
        with np.errstate(all="ignore"):
            v = np.linalg.solve(G, np.ones(k))
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(v)) or v.min() <= 0:
        return None
    Mr = rational(Mf)
    vr = [Fraction(float(x)) for x in v]
    Mv = _matvec(Mr, vr)
    ok = all(a < b for a, b in zip(Mv, vr, strict=True)) if discrete else all(a < 0 for a in Mv)
    return v if ok else None


def round_up(x: Fraction) -> float:
    """The smallest float ``>= x``."""
    f = float(x)
    return f if Fraction(f) >= x else math.nextafter(f, math.inf)


def steady_gain_upper(M: Any, N: Any, C: Any, discrete: bool = True) -> float | None:
    """A proven upper bound of the steady gain ``||C (I - M)^{-1} N||_2`` of a positive system.

    ``M >= 0`` Schur (discrete) or Metzler Hurwitz (continuous, ``||-C M^{-1} N||_2``), with
    ``N, C >= 0``. Method: a float candidate ``Z ~ (I - M)^{-1} N``, enlarged along a proven
    Lyapunov vector until ``(I - M) Z >= N`` holds exactly; then ``0 <= (I - M)^{-1} N <= Z``
    (``(I - M)^{-1} >= 0``), so ``0 <= G <= C Z`` and ``||G||_2 <= ||C Z||_2`` (the spectral
    norm is monotone on nonnegative matrices). ``||C Z||_2`` is bounded by a float ``s`` with
    ``s^2 I - (C Z)^T (C Z) > 0`` proven by :func:`is_positive_definite`.

    Returns
    -------
    float or None
        The bound, rounded up; None when no proof was found (not stable, or not positive).
    """
    Mf, Nf, Cf = (np.asarray(a, dtype=float) for a in (M, N, C))
    k = Mf.shape[0]
    if Nf.size == 0 or Cf.size == 0:
        return 0.0
    v = linear_lyapunov(Mf, discrete)
    if v is None or Nf.min() < 0 or Cf.min() < 0:
        return None
    G = np.eye(k) - Mf if discrete else -Mf
    Z0 = np.maximum(np.linalg.solve(G, Nf), 0.0)
    Gr, Nr, Cr = rational(G), rational(Nf), rational(Cf)
    scale = max(float(np.abs(Z0).max()), float(np.abs(Nf).max()), 1e-300)
    for step in _STEPS:
        Z = Z0 * (1 + step) + step * scale * v[:, None] / float(v.max())
        Zr = rational(Z)
        if np.all(Gr @ Zr >= Nr):
            break
    else:
        return None
    Y = Cr @ Zr  # (l, q), >= 0
    if min(Y.shape) == 1:  # a vector: its 2-norm squared is a rational sum, exactly
        return round_up(_sqrt_up(sum((y * y for y in Y.ravel()), Fraction(0))))
    YtY = Y.T @ Y
    s2 = float(np.linalg.norm(np.asarray(Y, dtype=float), 2)) ** 2
    for step in _STEPS:
        t = Fraction(s2 * (1 + step) + 1e-300)
        if is_positive_definite(t * eye(YtY.shape[0]) - YtY):
            return round_up(_sqrt_up(t))
    return None  # pragma: no cover - t exceeds the largest eigenvalue by construction


def _sqrt_up(t: Fraction) -> Fraction:
    """A rational ``>= sqrt(t)``."""
    r = Fraction(math.sqrt(float(t)))
    while r * r < t:  # at most a step or two: math.sqrt is correctly rounded
        r = Fraction(math.nextafter(float(r), math.inf))
    return r
