"""The reference generator's gain: Lemma 1's bound ``mu >= ||A_0||_2 / min_p lambda_2(L_p) + 1``.

With that ``mu`` every generator state ``w_i`` stays nonnegative and the disagreement decays like
``e^{-lambda t}`` with ``lambda = min_p lambda_2(L_p)`` (Lemma 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse

from ..errors import DesignError
from ..topology import Graph, laplacian_lambda2
from ..validation import Array


def algebraic_connectivity(graph: Graph | Any) -> float:
    """``lambda_2`` of a graph's Laplacian (only that eigenvalue is computed).

    Dense ``eigvalsh`` up to :data:`~posc_env.topology.DENSE_EIG_MAX` nodes; above, sparse
    shift-invert Lanczos (``eigsh`` about ``sigma = -1``, where ``L + I`` is positive definite),
    so N = 1000 takes milliseconds (:func:`posc_env.topology.laplacian_lambda2`). A
    :class:`Graph` keeps its value (graphs are immutable) and is never made dense above that
    size. One agent: ``inf`` (nothing to agree with: Lemma 1's bound is then 1; fuzzing found
    that 0 here made the design of every one-agent scenario fail with "not connected").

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


def lemma1_bound(A0: Any, graphs: Sequence[Graph | Any] | None = None, *, lambdas: Any = None):
    """Smallest generator gain Lemma 1 allows: ``||A_0||_2 / min_p lambda_2(L_p) + 1``.

    Parameters
    ----------
    A0 : (n0, n0) array_like
        The pattern's state matrix.
    graphs : sequence of Graph or (N, N) Laplacians, optional
        The switching set.
    lambdas : (p,) array_like, optional
        ``lambda_2`` of each graph, instead of ``graphs``.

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
    return float(np.linalg.norm(np.asarray(A0, dtype=float), 2) / lam_min + 1.0)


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
        return np.array([algebraic_connectivity(g) for g in graphs])
    lam = np.atleast_1d(np.asarray(lambdas, dtype=float))
    if lam.size == 0:
        raise DesignError("Lemma 1 needs at least one graph (or its lambda_2)")
    return lam
