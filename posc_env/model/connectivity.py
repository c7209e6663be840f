"""Algebraic connectivity ``lambda_2`` of a Laplacian: a computed value, and a proven lower bound.

Lemma 1 needs ``mu >= ||A_0||_2 / lambda + 1`` with ``lambda = min_p lambda_2(L_p)``. Any
``lambda`` *below* the true ``lambda_2`` only makes the bound larger, so a proven lower bound
is all the lemma needs; :func:`certify_lambda2` gives one, :func:`laplacian_lambda2` the
computed value (an estimate to rounding error, nothing proven).

The certificate (inertia of a shifted factorisation)
----------------------------------------------------
For a symmetric ``L`` with ``lambda_1(L) <= 0`` (a Laplacian: ``L 1 = 0``) and a shift
``sigma > 0``, ``L - sigma I`` has exactly one negative eigenvalue if and only if
``lambda_2(L) > sigma``. :func:`certify_lambda2` proves a slightly weaker statement from one
sparse factorisation, at ``sigma`` just below the computed ``lambda_2``:

1. ``A = fl(L - sigma I)`` differs from ``L - sigma I`` on the diagonal only, by at most
   ``u max_i |A_ii|`` (``u = 2^-53``; off-diagonal entries are copied exactly).
2. SuperLU factors ``P^T A P = L_f U`` with a symmetric fill-reducing ordering ``P``
   (``SymmetricMode``, diagonal pivots only; that no row was exchanged is checked:
   ``perm_r == perm_c``). Gaussian elimination without row exchanges that runs to completion
   gives factors with ``L_f U = P^T A P + dA``, ``|dA| <= gamma_N |L_f| |U|`` entrywise,
   ``gamma_N = N u / (1 - N u)``, whatever the order of the inner sums (Higham, *Accuracy and
   Stability of Numerical Algorithms*, 2nd ed., Theorem 9.3).
3. With ``D = diag(U)`` and ``F = U - D L_f^T`` (rounding-level, strictly upper), the symmetric
   matrix ``S = L_f D L_f^T`` satisfies ``S - P^T A P = dA - L_f F =: E``, so
   ``||E||_2 <= ||E||_inf <= gamma_N max_i (|L_f| |U| 1)_i + max_i (|L_f| |F| 1)_i``
   (``E`` is symmetric; both terms are computed by sparse products with nonnegative entries,
   the rounding of ``F`` itself is added, and the total is inflated by 1 %).
4. ``S`` is congruent to ``D`` (``L_f`` is unit lower triangular), so by Sylvester's law of
   inertia it has as many negative eigenvalues as ``D`` has negative entries. If exactly one
   entry of ``D`` is negative and none is zero, ``lambda_2(S) > 0``, and Weyl's inequality gives
   ``lambda_2(L) > sigma - ||E||_2 - u max_i |A_ii|``.

The returned ``lower`` is that number, rounded down. What is assumed: IEEE-754 double arithmetic
with round to nearest and no underflow (Higham's standard model; the pivots are checked to be
normal numbers), and that SuperLU computes its factors by Gaussian elimination, in any blocking
or order of summation, with at most one extra rounding per multiplier (a division done as a
product with a reciprocal); ``gamma_N`` covers that, every inner product having fewer than N
terms. The 1 % inflation covers the rounding of the bound's own sums and products.
Nothing is estimated: when a step fails (a wrong estimate, a row exchange, a zero pivot, a
large error term), the shift is lowered and the check repeated; when no shift works,
``lower = 0`` (nothing proven).

Cost: one sparse LU of ``L - sigma I`` for the certificate and one of ``L + tau I`` for the
estimate (a fill-reducing minimum-degree ordering; shift-invert Lanczos around ``-tau``), both
sparse, no N x N matrix. For the random scenarios' graphs (a spanning tree plus ``N / 2``
random edges) the two factors hold about 25 N entries at N = 1000 and 165 N at N = 10,000
(about N^2 / 60: an expander has no small separators), so time and memory grow faster than N:
about a second and 20 MB a graph at N = 10,000, ten seconds at 20,000, on a shared 2-core machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from posc_env.errors import ValidationError

#: Laplacians up to this many nodes get a dense eigenvalue solve (:func:`laplacian_lambda2`).
DENSE_EIG_MAX = 300

#: Shift of the estimate's shift-invert Lanczos (``L + tau I`` is factored): small against
#: ``lambda_2`` of a graph with 0/1 weights, so that ``lambda_2`` and ``lambda_3`` separate.
ESTIMATE_SHIFT = 1e-3

#: The certificate is first tried at ``sigma = (1 - CERTIFY_GAP) * estimate``.
CERTIFY_GAP = 1e-6

#: Shifts tried after the first, as fractions of the estimate, before halving further.
_BACKOFF = (1.0 - 1e-3, 0.95, 0.5)

#: Halvings of the shift below ``_BACKOFF[-1] * estimate`` before giving up.
_HALVINGS = 40

_U = 2.0**-53


@dataclass(frozen=True)
class Lambda2Certificate:
    """A proven lower bound on ``lambda_2`` of a symmetric matrix (see the module docstring).

    Attributes
    ----------
    lower : float
        Proven: ``lambda_2 >= lower`` (``0`` when nothing could be proven, ``inf`` for one node).
    estimate : float
        The computed ``lambda_2`` (:func:`laplacian_lambda2`), not proven.
    shift : float
        The shift ``sigma`` whose factorisation proved the bound.
    error : float
        The bound on the factorisation's error, ``lower = sigma - error`` (rounded down).
    tries : int
        Factorisations it took (1 when the first shift worked).
    """

    lower: float
    estimate: float
    shift: float
    error: float
    tries: int


def laplacian_lambda2(L: Any) -> float:
    """``lambda_2`` of a symmetric Laplacian, dense (N, N) array or scipy sparse, as computed.

    Dense ``eigvalsh`` up to :data:`DENSE_EIG_MAX` nodes; above, shift-invert Lanczos about
    ``-ESTIMATE_SHIFT`` through one sparse LU of ``L + tau I`` (minimum-degree ordering: about
    0.5 s at N = 10,000). One node: ``inf`` (trivially connected, nothing to agree with;
    Lemma 1's bound ``||A0|| / lambda_2 + 1`` is then 1). An estimate, accurate to rounding
    error when Lanczos converges; :func:`certify_lambda2` proves a bound.
    """
    N = L.shape[0]
    if N < 2:
        return math.inf
    if N <= DENSE_EIG_MAX:
        dense = L.toarray() if scipy.sparse.issparse(L) else np.asarray(L, dtype=float)
        return float(np.linalg.eigvalsh(dense)[1])
    Ls = scipy.sparse.csc_matrix(L, dtype=float)
    tau = ESTIMATE_SHIFT
    lu = _symmetric_lu(Ls + tau * scipy.sparse.identity(N, format="csc"))
    op = scipy.sparse.linalg.LinearOperator((N, N), matvec=lu.solve, dtype=float)
    vals = scipy.sparse.linalg.eigsh(
        Ls,
        k=2,
        sigma=-tau,
        OPinv=op,
        which="LM",
        v0=np.linspace(1.0, 2.0, N),  # deterministic start, not orthogonal to any eigenvector
        return_eigenvectors=False,
    )
    return float(np.sort(vals)[1])


def certify_lambda2(L: Any, estimate: float | None = None) -> Lambda2Certificate:
    """A proven lower bound on ``lambda_2`` of a symmetric matrix with ``lambda_1 <= 0``.

    Parameters
    ----------
    L : (N, N) array_like or scipy sparse matrix
        A Laplacian (symmetric, ``L 1 = 0``); only symmetry and ``lambda_1 <= 0`` are used.
    estimate : float, optional
        The computed ``lambda_2`` (:func:`laplacian_lambda2` when not given). It only chooses
        the shift: a wrong estimate costs further factorisations, never a wrong bound.

    Returns
    -------
    Lambda2Certificate
        ``lower`` within ``CERTIFY_GAP`` (relative) of the estimate when the first shift
        works, ``0`` when nothing could be proven (a disconnected graph: ``lambda_2 = 0``).

    Raises
    ------
    ValidationError
        For a matrix that is not square and symmetric.
    """
    Ls = scipy.sparse.csc_matrix(L, dtype=float)
    N = Ls.shape[0]
    if Ls.shape != (N, N) or (Ls - Ls.T).count_nonzero():
        raise ValidationError(f"lambda_2 needs a square symmetric matrix; found shape {Ls.shape}")
    if N < 2:
        return Lambda2Certificate(math.inf, math.inf, math.inf, 0.0, 0)
    est = laplacian_lambda2(Ls) if estimate is None else float(estimate)
    if not est > 0 or not math.isfinite(est):
        return Lambda2Certificate(0.0, est, 0.0, math.inf, 0)
    shifts = [est * (1.0 - CERTIFY_GAP)] + [est * f for f in _BACKOFF]
    shifts += [shifts[-1] * 0.5**k for k in range(1, _HALVINGS + 1)]
    for tries, sigma in enumerate(shifts, start=1):
        error = inertia_error(Ls, sigma)
        if error is not None and error < sigma:
            lower = (sigma - error) * (1.0 - 4.0 * _U)  # round the subtraction down
            return Lambda2Certificate(lower, est, sigma, error, tries)
    return Lambda2Certificate(0.0, est, 0.0, math.inf, len(shifts))


def inertia_error(L: Any, sigma: float) -> float | None:
    """Proof step of :func:`certify_lambda2` at one shift.

    Parameters
    ----------
    L : (N, N) scipy sparse matrix
        Symmetric.
    sigma : float
        The shift.

    Returns
    -------
    float or None
        ``e`` such that ``lambda_2(L) > sigma - e`` is proven (module docstring, steps 1-4), or
        ``None`` when the factorisation of ``L - sigma I`` does not show exactly one negative
        pivot (``sigma`` above ``lambda_2``, or a failure of the factorisation).
    """
    N = L.shape[0]
    A = scipy.sparse.csc_matrix(L - sigma * scipy.sparse.identity(N, format="csc"))
    shift_rounding = _U * float(np.abs(A.diagonal()).max())
    try:
        lu = _symmetric_lu(A)
    except RuntimeError:  # an exactly zero pivot
        return None
    del A
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None  # a row exchange: not a symmetric factorisation
    # Memory: the factors are the only large objects; at most three copies live at once.
    Lc = lu.L  # CSC: column i holds L_ji, j >= i
    Ur = lu.U.tocsr()  # CSR: row i holds U_ij, j >= i
    del lu
    Lc.sort_indices()
    Ur.sort_indices()
    d = Ur.diagonal()
    tiny = np.finfo(float).tiny
    if (
        not np.isfinite(d).all()
        or np.count_nonzero(np.abs(d) < tiny) > 0  # a zero or subnormal pivot
        or np.count_nonzero(d < 0) != 1
        or not _triangular(Lc)
        or not _triangular(Ur)
        or not np.array_equal(Lc.diagonal(), np.ones(N))
    ):
        return None
    # F = U - D L_f^T, row i: U_ij - d_i L_ji (one product, one subtraction each: their
    # rounding is added below as 2u (|U| + |D L_f^T|)).
    row_U = _abs_sums(Ur)
    row_DLt = np.abs(d) * _abs_sums(Lc)  # |D L^T| 1: d_i times column i of L
    row_F = _asymmetry_row_sums(Ur, Lc, d)  # overwrites Ur
    del Ur
    Lc.data = np.abs(Lc.data)
    n_u = N * _U
    gamma = n_u / (1.0 - n_u)
    term_dA = gamma * float((Lc @ row_U).max())
    term_LF = float((Lc @ (row_F + 2.0 * _U * (row_U + row_DLt))).max())
    error = 1.01 * (term_dA + term_LF + shift_rounding)
    return error if math.isfinite(error) else None


def _symmetric_lu(A: Any) -> Any:
    """SuperLU of a symmetric matrix with a symmetric minimum-degree ordering and diagonal
    pivots (``P^T A P = L U``; far less fill than the default column ordering)."""
    return scipy.sparse.linalg.splu(
        A,
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options={"SymmetricMode": True},
    )


def _asymmetry_row_sums(Ur: Any, Lc: Any, d: Any) -> Any:
    """``|U - D L^T| 1`` from ``U`` as CSR and ``L`` as CSC, both with sorted indices: row ``i``
    of ``U`` against column ``i`` of ``L``. When the two patterns agree (SuperLU's symmetric
    mode), in place in ``Ur.data``; otherwise by a sparse subtraction."""
    if np.array_equal(Ur.indptr, Lc.indptr) and np.array_equal(Ur.indices, Lc.indices):
        Ur.data -= np.repeat(d, np.diff(Lc.indptr)) * Lc.data
        return _abs_sums(Ur)
    return _abs_sums((Ur - scipy.sparse.diags(d) @ Lc.T).tocsr())


def _abs_sums(M: Any) -> Any:
    """Sums of ``|entries|`` along the compressed axis: row sums of a CSR matrix, column sums
    of a CSC one (no copy of the index arrays)."""
    counts = np.diff(M.indptr)
    owner = np.repeat(np.arange(M.shape[0] if M.format == "csr" else M.shape[1]), counts)
    return np.bincount(owner, weights=np.abs(M.data), minlength=len(counts))


def _triangular(M: Any) -> bool:
    """Whether every stored index is at or after its own column (CSC: lower triangular) or row
    (CSR: upper triangular)."""
    owner = np.repeat(np.arange(len(M.indptr) - 1), np.diff(M.indptr))
    return bool(np.all(M.indices >= owner))
