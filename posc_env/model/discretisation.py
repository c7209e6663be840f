"""Exact zero-order-hold discretisation of positive linear systems.

For ``x' = A x + B u + D d(t)`` with ``u`` held constant over a step of length ``h``::

    x(t + h) = Ad x(t) + Bd u + ∫_0^h e^{A (h - s)} D d(t + s) ds,
    Ad = e^{A h},  Bd = ∫_0^h e^{A s} ds B.

Both come from one matrix exponential of the augmented matrix ``[[A, B], [0, 0]]`` (Van Loan).
For a Metzler ``A`` and ``B >= 0`` they are nonnegative; entries that come out negative by
round-off (at most ``ROUNDOFF`` in magnitude) are set to zero, anything larger is an error.

Every result is checked to be finite: matrices that are finite but so stiff or so unstable that
the exponential over the sampling period overflows (a stable Metzler entry of ``-1e40``, an
unstable agent over a long step) raise :class:`~posc_env.errors.DiscretisationError` naming the
agent (the ``where`` argument of every function here) and the period ``h``, instead of
stepping into NaN.

The disturbance integral is exact for the closed forms of :mod:`posc_env.model.disturbance`: on a
piece
where ``d(t + s) = alpha + beta sin(w (t+s)) + gamma cos(w (t+s))``, the integral is
``J0 alpha + (sin(wt) Jc + cos(wt) Js) beta + (cos(wt) Jc - sin(wt) Js) gamma`` with

    J0 = ∫_0^h e^{A(h-s)} D ds,  Jc = ∫_0^h e^{A(h-s)} D cos(w s) ds,
    Js = ∫_0^h e^{A(h-s)} D sin(w s) ds,

all read off one exponential of an augmented matrix with a cosine/sine oscillator and a
constant channel. For a callable
``d`` the integral is Gauss--Legendre quadrature with ``QUAD_NODES`` nodes per step (exact for
``d`` polynomial of degree ``2 QUAD_NODES - 1`` on the step).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from posc_env.errors import DiscretisationError
from posc_env.validation import Array

__all__ = [
    "DiscretisationError",
    "check_exponential",
    "clip_roundoff",
    "consensus_exponential",
    "disturbance_kernels",
    "quadrature_kernels",
    "zoh",
]


def _prefix(where: str) -> str:
    return f"{where}: " if where else ""


def check_exponential(E: Array, what: str, h: float, where: str = "") -> Array:
    """``E`` unchanged if every entry is finite, else a :class:`DiscretisationError`."""
    if not np.isfinite(E).all():
        raise DiscretisationError(
            f"{_prefix(where)}{what} over the sampling period h = {h:g} s is not finite (the "
            "matrix exponential overflows: the dynamics are too stiff or too unstable for this "
            "period)"
        )
    return E


#: Largest negative round-off tolerated (and zeroed) in a matrix that must be nonnegative.
ROUNDOFF = 1e-12
#: Gauss--Legendre nodes per step for callable disturbances.
QUAD_NODES = 4


def clip_roundoff(M: Array, what: str, h: float | None = None, where: str = "") -> Array:
    """Zero negative round-off in a matrix that is nonnegative in exact arithmetic.

    A larger negative entry means the exponential was computed inaccurately (matrices too badly
    scaled for the period ``h``): a :class:`DiscretisationError` naming ``where`` and ``h``.
    """
    scale = max(1.0, float(np.abs(M).max(initial=0.0)))
    low = float(M.min(initial=0.0))
    if low < -ROUNDOFF * scale:
        period = f" over the sampling period h = {h:g} s" if h is not None else ""
        raise DiscretisationError(
            f"{_prefix(where)}{what}{period}: entry {low:g} is negative beyond round-off (the "
            "matrix exponential is inaccurate: the matrices are too badly scaled for this period)"
        )
    return np.where(M < 0, 0.0, M)


def zoh(A: Array, B: Array, h: float, where: str = "") -> tuple[Array, Array]:
    """Exact ZOH pair ``(Ad, Bd)`` for step ``h``.

    Parameters
    ----------
    A : (n, n) array_like
        Metzler state matrix.
    B : (n, m) array_like
        Nonnegative input matrix.
    h : float
        Step length in seconds.
    where : str
        Who the matrices belong to (``"agent_3"``), for the error message.

    Returns
    -------
    Ad : (n, n) ndarray
    Bd : (n, m) ndarray

    Raises
    ------
    DiscretisationError
        ``e^{Ah}`` or ``Bd`` is not finite.
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = check_exponential(_expm(M * h), "the zero-order hold (e^{A h}, Bd)", h, where)
    return clip_roundoff(E[:n, :n], "e^{A h}", h, where), clip_roundoff(E[:n, n:], "Bd", h, where)


def disturbance_kernels(
    A: Array, D: Array, h: float, omega: float, where: str = ""
) -> tuple[Array, Array, Array]:
    """``(J0, Jc, Js)`` of the module docstring, each of shape (n, q).

    ``J0`` is nonnegative; ``Jc`` and ``Js`` are not in general (they weight a sinusoid).
    ``where`` names the agent in the :class:`DiscretisationError` of a non-finite result.
    """
    n, q = D.shape
    c, s, o = n, n + q, n + 2 * q  # channels: cos, sin, constant
    M = np.zeros((n + 3 * q, n + 3 * q))
    M[:n, :n] = A
    M[:n, c:s] = D  # x' = A x + D (cos channel + constant channel)
    M[:n, o:] = D
    M[c:s, s:o] = -omega * np.eye(q)  # c' = -w s
    M[s:o, c:s] = omega * np.eye(q)  # s' = w c
    E = check_exponential(_expm(M * h), "the disturbance kernel e^{A s} D", h, where)
    # Column blocks are responses to a unit initial channel: c(0)=I gives cos, s(0)=I gives
    # c = -sin, o(0)=I gives the constant.
    Jc = E[:n, c:s]
    Js = -E[:n, s:o]
    J0 = clip_roundoff(E[:n, o:], "∫e^{As}ds D", h, where)
    return J0, Jc, Js


def quadrature_kernels(
    A: Array, D: Array, h: float, nodes: int = QUAD_NODES, where: str = ""
) -> tuple[Array, Array]:
    """Gauss--Legendre rule for ``∫_0^h e^{A(h-s)} D d(t+s) ds``.

    ``where`` names the agent in the :class:`DiscretisationError` of a non-finite result.

    Returns
    -------
    offsets : (nodes,) ndarray
        Sample offsets ``s_k`` in ``(0, h)``.
    weights : (nodes, n, q) ndarray
        ``w_k e^{A (h - s_k)} D`` (nonnegative), so the integral is
        ``sum_k weights[k] @ d(t + s_k)``.
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    s = 0.5 * h * (x + 1.0)
    wk = 0.5 * h * w
    mats = np.stack(
        [
            clip_roundoff(_expm(A * (h - sk)), "e^{A s}", h, where) @ D * wkk
            for sk, wkk in zip(s, wk, strict=True)
        ]
    )
    return s, check_exponential(mats, "the quadrature weights e^{A s} D", h, where)


def consensus_exponential(
    laplacian: Array,
    mu: float,
    h: float,
    eig: tuple[Array, Array] | None = None,
    where: str = "generator",
) -> Array:
    """``e^{-mu L h}`` for a symmetric Laplacian, by its eigendecomposition (nonnegative).

    The generator ``W' = W A0^T - mu L W`` (rows ``w_i^T``) has the exact solution
    ``W(t + h) = e^{-mu L h} W(t) e^{A0^T h}`` because ``I (x) A0`` and ``L (x) I`` commute.
    ``eig`` is ``np.linalg.eigh(laplacian)`` when the caller has it already.
    """
    lam, V = np.linalg.eigh(laplacian) if eig is None else eig
    with np.errstate(over="ignore", invalid="ignore"):
        E = (V * np.exp(-mu * h * lam)) @ V.T
    return clip_roundoff(check_exponential(E, "e^{-mu L h}", h, where), "e^{-mu L h}", h, where)


def _expm(M: Array) -> Array:
    """``scipy.linalg.expm`` with its overflow warnings silenced (the caller checks finiteness)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return expm(M)
