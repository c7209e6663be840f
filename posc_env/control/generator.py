"""The reference generator's gain: Lemma 1's bound ``mu >= ||A_0||_2 / min_p lambda_2(L_p) + 1``.

With that ``mu`` every generator state ``w_i`` stays nonnegative and the disagreement decays like
``e^{-lambda t}`` with ``lambda = min_p lambda_2(L_p)`` (Lemma 1).

What is proven. The bound is only ever made *larger* by a smaller ``lambda`` or a larger
``||A_0||_2``, so :func:`lemma1_bound` on graphs uses, for each graph, the proven lower bound on
``lambda_2`` of :func:`lambda2_lower_bound` (:mod:`posc_env.connectivity`: the inertia of a
sparse factorisation, with its rounding error bounded), and ``||A_0||_2`` as computed by LAPACK's
backward-stable SVD, enlarged by a relative ``NORM_SLACK`` to cover its rounding. A gain that
passes :func:`check_generator_gain` on graphs therefore meets Lemma 1's condition with the true
``lambda_2``, not just with its computed value. Values passed as ``lambdas=`` are taken as given
(proven only if they are proven lower bounds, such as ``AssumptionReport.lambda2_lower``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse

from ..connectivity import certify_lambda2
from ..errors import DesignError
from ..topology import Graph, laplacian_lambda2
from ..validation import Array

#: Relative enlargement of the computed ``||A_0||_2``: far above the SVD's rounding error for any
#: pattern order that fits in memory (a small multiple of ``n0`` times ``2^-53``).
NORM_SLACK = 1e-12


def algebraic_connectivity(graph: Graph | Any) -> float:
    """``lambda_2`` of a graph's Laplacian as computed (an estimate; Lemma 1 uses
    :func:`lambda2_lower_bound`).

    Dense ``eigvalsh`` up to :data:`~posc_env.connectivity.DENSE_EIG_MAX` nodes; above, sparse
    shift-invert Lanczos through one sparse LU with a minimum-degree ordering
    (:func:`posc_env.connectivity.laplacian_lambda2`). A :class:`Graph` keeps its value (graphs
    are immutable) and is never made dense above that size. One agent: ``inf`` (nothing to
    agree with: Lemma 1's bound is then 1; fuzzing found that 0 here made the design of every
    one-agent scenario fail with "not connected").

    Parameters
    ----------
    graph : Graph, (N, N) array_like or scipy sparse matrix
        A graph, or its symmetric Laplacian.

    Returns
    -------
    float
    """
    if isinstance(graph, Graph):
        return graph.lambda2()
    return laplacian_lambda2(graph if scipy.sparse.issparse(graph) else np.asarray(graph, float))


def lambda2_lower_bound(graph: Graph | Any) -> float:
    """A proven lower bound on ``lambda_2`` of a graph's Laplacian (what Lemma 1 needs).

    :func:`posc_env.connectivity.certify_lambda2`: within a relative 1e-6 of
    :func:`algebraic_connectivity` when the certificate's first shift works; ``0`` when nothing
    can be proven (a disconnected graph); ``inf`` for one agent. A :class:`Graph` keeps its
    certificate.

    Parameters
    ----------
    graph : Graph, (N, N) array_like or scipy sparse matrix
        A graph, or its symmetric Laplacian.

    Returns
    -------
    float
    """
    if isinstance(graph, Graph):
        return graph.lambda2_certificate().lower
    return certify_lambda2(
        graph if scipy.sparse.issparse(graph) else np.asarray(graph, float)
    ).lower


def lemma1_bound(A0: Any, graphs: Sequence[Graph | Any] | None = None, *, lambdas: Any = None):
    """Smallest generator gain Lemma 1 allows: ``||A_0||_2 / min_p lambda_2(L_p) + 1``.

    Proven sufficient on ``graphs`` (module docstring): each ``lambda_2`` is replaced by its
    proven lower bound (:func:`lambda2_lower_bound`) and ``||A_0||_2`` is enlarged by
    ``NORM_SLACK``, so the value returned is at least the bound with the true values.

    Parameters
    ----------
    A0 : (n0, n0) array_like
        The pattern's state matrix.
    graphs : sequence of Graph or (N, N) Laplacians, optional
        The switching set.
    lambdas : (p,) array_like, optional
        ``lambda_2`` of each graph (or lower bounds on them), instead of ``graphs``.

    Returns
    -------
    float
    """
    lam = _lambdas(graphs, lambdas)
    lam_min = float(np.min(lam))
    if lam_min <= 0:
        raise DesignError(
            f"Lemma 1 needs connected graphs: lambda_2 = {lam_min:.3g} for graph "
            f"{int(np.argmin(lam))} (Assumption 2)"
        )
    norm = float(np.linalg.norm(np.asarray(A0, dtype=float), 2)) * (1.0 + NORM_SLACK)
    return float(norm / lam_min + 1.0)


def check_generator_gain(
    mu: float, A0: Any, graphs: Sequence[Graph | Any] | None = None, *, lambdas: Any = None
) -> float:
    """Check ``mu`` against Lemma 1; return the bound.

    Parameters
    ----------
    mu : float
        Generator gain.
    A0, graphs, lambdas
        As in :func:`lemma1_bound`.

    Returns
    -------
    float
        The bound (``mu`` is at least this).

    Raises
    ------
    DesignError
        ``"generator gain mu = ... is below Lemma 1's bound ..."``.
    """
    lam = _lambdas(graphs, lambdas)
    bound = lemma1_bound(A0, lambdas=lam)
    if float(mu) < bound:
        raise DesignError(
            f"generator gain mu = {float(mu):g} is below Lemma 1's bound ||A0|| / min lambda_2 "
            f"+ 1 = {bound:.4g} (min lambda_2 = {float(np.min(lam)):.4g} over "
            f"{len(lam)} graph(s))"
        )
    return bound


def _lambdas(graphs: Sequence[Graph | Any] | None, lambdas: Any) -> Array:
    if lambdas is None:
        if not graphs:
            raise DesignError("Lemma 1 needs at least one graph (or its lambda_2)")
        return np.array([lambda2_lower_bound(g) for g in graphs])
    lam = np.atleast_1d(np.asarray(lambdas, dtype=float))
    if lam.size == 0:
        raise DesignError("Lemma 1 needs at least one graph (or its lambda_2)")
    return lam
