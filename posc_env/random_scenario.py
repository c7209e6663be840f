"""Random scenarios that satisfy Assumptions 1-3 and admit the paper's design, by construction.

Construction (all draws from one ``np.random.default_rng(seed)``):

Pattern.
    ``A_0 = V^{-1} Λ V`` with ``Λ = diag(λ_1 >= ... >= λ_n0 >= 0)`` (growth rates in
    ``[0, growth]``) and ``V`` unit upper triangular with nonnegative entries, so that the rows of
    ``V`` are nonnegative *left* eigenvectors of ``A_0`` (for ``n0 = 2`` this is exactly the
    paper's ``A_0 = [[0.01, 0.01], [0, 0]]``, ``V = [[1, 1], [0, 1]]``); ``V = I`` (diagonal
    ``A_0``) when the product is not Metzler. ``C_0 = Γ V`` with ``Γ >= 0``.
Agents.
    With ``X = α V`` and ``U = β V`` the regulator equations become
    ``A α + B β = α Λ``, ``C α = Γ``: a *diagonal* pattern. The states are split into ``l``
    output states (``C = [diag(c), 0]``), ``m - l`` further actuated states, and the
    unactuated rest; every input drives one actuated state (``B`` has one positive entry per
    column, on distinct rows, so ``B B^T`` is diagonal and the Metzler condition of Theorem 1
    holds for every diagonal ``Q``). Then

    - ``α`` of the output states is ``diag(c)^{-1} Γ``, of the other actuated states random
      ``>= 0``;
    - the unactuated block ``A_uu`` is Metzler and diagonally dominant in rows and columns
      (Hurwitz, with ``A_uu + A_uu^T < 0``) and ``A_ua >= 0``, so
      ``α_u[:, c] = (λ_c I - A_uu)^{-1} A_ua α_a[:, c] >= 0`` (inverse of an M-matrix);
    - each actuated row takes ``β`` from its own equation, its couplings scaled down until
      ``β >= 0``.

    Non-output states form a diagonally dominant Metzler block (detectable through diagonal
    ``P``), output states are actuated (stabilisable through diagonal ``Q``): Theorems 1 and 2
    are feasible, and the disturbance matrix ``D`` is scaled so that the default ``gamma`` holds
    with room to spare (the tests run :func:`posc_env.control.design` over many seeds).
    Regulator equations need ``m >= l`` for a generic ``C_0``, so input sizes below ``l`` are
    skipped. States are finally permuted at random.
Graphs.
    A random spanning tree (each node joins a random earlier one, in a random order) plus
    ``extra_edges * N`` random extra edges: connected (Assumption 2), O(N) to build.
    Periodic switching through all graphs; ``generator_gain`` is Lemma 1's bound times
    ``mu_factor``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .control.generator import algebraic_connectivity, lemma1_bound
from .errors import ValidationError
from .scenario import Scenario
from .systems import Agent, Pattern
from .topology import Graph
from .validation import Array


def random_scenario(
    n_agents: int,
    seed: int | None = None,
    orders: Sequence[int] = (2, 3, 4),
    inputs: Sequence[int] = (1, 2),
    l: int = 1,
    q: int = 1,
    n_types: int | None = None,
    n_graphs: int = 2,
    *,
    n0: int = 2,
    growth: float = 0.02,
    extra_edges: float = 0.5,
    period: float = 10.0,
    mu_factor: float = 1.2,
    gamma: float | None = 10.0,
    disturbance: str = "abs_sin",
    name: str | None = None,
) -> Scenario:
    """A random heterogeneous scenario for which the paper's design is feasible.

    Parameters
    ----------
    n_agents : int
        Number of agents N (>= 1).
    seed : int, optional
        Seed of the only random generator used.
    orders : sequence of int
        Agent orders ``n_i`` to draw from (each >= ``l``).
    inputs : sequence of int
        Input sizes ``m_i`` to draw from; sizes below ``l`` or above the order are skipped.
    l : int
        Output size (common to all agents and the pattern).
    q : int
        Disturbance size.
    n_types : int, optional
        Number of distinct agent dynamics (the design runs once per type); default
        ``min(N, len(orders) * len(inputs))``. Type ``k`` has order ``orders[k % len(orders)]``.
    n_graphs : int
        Size of the switching set.
    n0 : int
        Pattern order.
    growth : float
        Largest growth rate of the pattern (eigenvalues of ``A_0`` lie in ``[0, growth]``).
    extra_edges : float
        Extra random edges per agent beyond the spanning tree.
    period : float
        Dwell time of the periodic switching.
    mu_factor : float
        ``generator_gain = mu_factor *`` Lemma 1's bound (>= 1).
    gamma : float or None
        Performance level stored in the scenario.
    disturbance : str or spec
        Default disturbance of the scenario.
    name : str, optional
        Default ``"random-N<N>-seed<seed>"``.

    Returns
    -------
    Scenario
        Agents ``agent_1 ... agent_N``.

    Raises
    ------
    ValidationError
        On impossible sizes (no input size ``>= l`` fits an order, ``l`` above every order, ...).
    """
    if isinstance(n_agents, bool) or not isinstance(n_agents, (int, np.integer)) or n_agents < 1:
        raise ValidationError(f"n_agents must be a positive integer; found {n_agents!r}")
    for label, v in (("l", l), ("q", q), ("n0", n0), ("n_graphs", n_graphs)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValidationError(f"{label} must be a positive integer; found {v!r}")
    if mu_factor < 1:
        raise ValidationError(f"mu_factor must be >= 1 (Lemma 1); found {mu_factor!r}")
    rng = np.random.default_rng(seed)
    combos = [(n, m) for m in inputs for n in orders if l <= m <= n]
    if not combos:
        raise ValidationError(
            f"no (order, inputs) pair with l = {l} <= inputs <= order among orders "
            f"{tuple(orders)} and inputs {tuple(inputs)}"
        )
    # order cycles fastest, so the first types cover every order
    combos.sort(key=lambda nm: (inputs.index(nm[1]), orders.index(nm[0])))
    k_types = min(n_agents, len(combos)) if n_types is None else int(n_types)
    if k_types < 1 or k_types > n_agents:
        raise ValidationError(f"n_types must be in 1..{n_agents}; found {n_types!r}")

    lam, V, A0 = _pattern(n0, growth, rng)
    Gamma = rng.uniform(0.2, 1.0, (l, n0)) * (rng.random((l, n0)) < 0.8)
    Gamma[np.arange(l), rng.integers(n0, size=l)] += 0.5  # every output follows the pattern
    pattern = Pattern(A0, Gamma @ V)

    types = [_agent_type(*combos[k % len(combos)], l, q, lam, Gamma, rng) for k in range(k_types)]
    assign = np.concatenate(
        [np.arange(k_types), rng.integers(k_types, size=n_agents - k_types)]
    ).astype(int)
    rng.shuffle(assign)
    agents = [Agent(f"agent_{i + 1}", *types[t]) for i, t in enumerate(assign)]

    graphs = [_random_graph(n_agents, extra_edges, rng, f"graphs[{p}]") for p in range(n_graphs)]
    if n_agents == 1:
        mu = 1.0
    else:
        bound = lemma1_bound(A0, lambdas=[algebraic_connectivity(g) for g in graphs])
        mu = float(mu_factor * bound)
    w0 = rng.uniform(0.0, 5.0, (n_agents, n0))
    return Scenario(
        agents,
        pattern,
        graphs,
        {"kind": "periodic", "period": period, "order": list(range(n_graphs))},
        disturbance=disturbance,
        generator_gain=mu,
        w0=w0,
        gamma=gamma,
        name=name or f"random-N{n_agents}-seed{seed}",
    )


def _pattern(n0: int, growth: float, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    lam = np.sort(rng.uniform(0.0, growth, n0))[::-1]
    if n0 > 1 and rng.random() < 0.5:
        lam[-1] = 0.0  # a constant mode, as in the paper
    V = np.eye(n0) + np.triu(rng.uniform(0.0, 1.0, (n0, n0)), 1)
    A0 = np.linalg.solve(V, np.diag(lam) @ V)
    off = A0 - np.diag(np.diag(A0))
    if off.min(initial=0.0) < -1e-12:
        V = np.eye(n0)
        A0 = np.diag(lam)
    A0 = np.where(np.abs(A0) < 1e-14, 0.0, A0) + 0.0  # rounding residue and -0.0
    return lam, V, A0


def _agent_type(
    n: int,
    m: int,
    l: int,
    q: int,
    lam: Array,
    Gamma: Array,
    rng: np.random.Generator,
) -> tuple[Array, Array, Array, Array]:
    """(A, B, C, D) of one agent type, built in the order outputs | actuated | unactuated."""
    n0 = lam.size
    act = m  # states 0..m-1 actuated, 0..l-1 of them outputs
    nu = n - act
    c = rng.uniform(0.5, 2.0, l)
    b = rng.uniform(0.5, 2.0, m)
    B = np.zeros((n, m))
    B[np.arange(m), np.arange(m)] = b
    C = np.zeros((l, n))
    C[np.arange(l), np.arange(l)] = c

    A = np.zeros((n, n))
    sparse = rng.random((n, n)) < 0.5
    A[sparse] = rng.uniform(0.1, 1.0, int(sparse.sum()))
    np.fill_diagonal(A, 0.0)
    # non-output block: Metzler, diagonally dominant by rows and columns (Hurwitz, detectable)
    no = slice(l, n)
    blk = A[no, no]
    dom = np.maximum(blk.sum(axis=0), blk.sum(axis=1))
    # rows/columns of the whole matrix enter through the off-block couplings too
    cross = np.maximum(A[no, :l].sum(axis=1), A[:l, no].sum(axis=0))
    A[np.arange(l, n), np.arange(l, n)] = -(dom + cross + rng.uniform(0.5, 1.5, n - l))
    # output states: anything from mildly unstable to stable
    A[np.arange(l), np.arange(l)] = rng.uniform(-2.0, 0.0, l)

    # regulator solution in pattern-eigenvector coordinates: A alpha + B beta = alpha diag(lam)
    alpha = np.zeros((n, n0))
    alpha[:l] = Gamma / c[:, None]
    alpha[l:act] = rng.uniform(0.0, 1.0, (act - l, n0))
    if nu:
        Auu = A[act:, act:]
        rhs = A[act:, :act] @ alpha[:act]
        for k in range(n0):
            alpha[act:, k] = np.linalg.solve(lam[k] * np.eye(nu) - Auu, rhs[:, k])
        alpha = np.maximum(alpha, 0.0)  # M-matrix inverse: only rounding can make it negative
    beta = np.zeros((m, n0))
    for k in range(act):
        akk = A[k, k]
        own = alpha[k] * (lam - akk)
        push = A[k] @ alpha - akk * alpha[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(push > 0, own / push, np.inf)
        theta = min(1.0, 0.9 * float(ratio.min(initial=np.inf)))
        if theta < 1.0:
            keep = A[k, k]
            A[k] *= max(theta, 0.0)
            A[k, k] = keep
            push = A[k] @ alpha - akk * alpha[k]
        beta[k] = np.maximum(own - push, 0.0) / b[k]

    D = rng.uniform(0.0, 0.5, (n, q)) * (rng.random((n, q)) < 0.6)
    D[rng.integers(n, size=q), np.arange(q)] += 0.2
    perm = rng.permutation(n)
    Pm = np.eye(n)[perm]
    return Pm @ A @ Pm.T, Pm @ B, C @ Pm.T, Pm @ D


def _random_graph(n: int, extra: float, rng: np.random.Generator, where: str) -> Graph:
    if n == 1:
        return Graph(1, [], where)
    order = rng.permutation(n)
    parents = [int(order[rng.integers(k)]) for k in range(1, n)]
    edges = [(int(order[k]), p) for k, p in zip(range(1, n), parents, strict=True)]
    n_extra = round(extra * n)
    if n_extra and n > 2:
        i = rng.integers(n, size=n_extra)
        j = rng.integers(n, size=n_extra)
        edges += [(int(a), int(b)) for a, b in zip(i, j, strict=True) if a != b]
    return Graph(n, edges, where)
