"""Assumptions 1-3 of the paper, checked on a whole scenario.

- Assumption 1: ``A_0`` Metzler with no eigenvalue of negative real part.
- Assumption 2: every graph of the switching set connected (``lambda_2(L_p) > 0``), *proven*:
  each graph gets a proven lower bound on ``lambda_2`` (:func:`~.generator.lambda2_lower_bound`,
  the inertia certificate of :mod:`posc_env.model.connectivity`), which is also what Lemma 1's bound
  on ``mu`` uses in :func:`posc_env.control.design`.
- Assumption 3: the regulator equations of every agent have a solution ``X_i >= 0``,
  ``U_i >= 0`` (solved once per agent type).

The model classes already reject most violations at construction (:class:`~posc_env.Pattern`,
:class:`~posc_env.model.topology.Graph`); these checks repeat them as :class:`DesignError` so that a
design never starts from data that bypassed them, and add Assumption 3, which needs a solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posc_env.control.generator import algebraic_connectivity, lambda2_lower_bound
from posc_env.control.regulator import solve_regulator
from posc_env.errors import DesignError
from posc_env.model.scenario import Scenario
from posc_env.model.systems import EIG_TOL, Pattern
from posc_env.validation import Array

#: ``lambda_2`` at or below this counts as a disconnected graph.
CONNECTIVITY_TOL = 1e-9


@dataclass(frozen=True)
class AssumptionReport:
    """What the checks found.

    Attributes
    ----------
    lambda2 : tuple of float
        ``lambda_2(L_p)`` of each graph, in order, as computed (an estimate).
    types : tuple of tuple of int
        Agent indices with identical dynamics (:meth:`Scenario.agent_types`).
    regulator : tuple of (X, U)
        One nonnegative regulator solution per type: X (n, n0), U (m, n0).
    lambda2_lower : tuple of float
        Proven lower bounds on ``lambda_2(L_p)`` (within a relative 1e-6 of ``lambda2``): the
        values Lemma 1's bound is computed from.
    """

    lambda2: tuple[float, ...]
    types: tuple[tuple[int, ...], ...]
    regulator: tuple[tuple[Array, Array], ...]
    lambda2_lower: tuple[float, ...] = ()


def check_pattern(pattern: Pattern) -> None:
    """Assumption 1; raises :class:`DesignError` naming the entry or eigenvalue."""
    A0 = np.asarray(pattern.A0)
    off = A0 - np.diag(np.diag(A0))
    if off.size and off.min() < 0:
        j, k = np.unravel_index(np.argmin(off), off.shape)
        raise DesignError(
            f"pattern: Assumption 1 fails: A0 must be Metzler; A0[{j}, {k}] = {A0[j, k]:g} "
            "is negative"
        )
    eig = np.linalg.eigvals(A0)
    worst = eig[np.argmin(eig.real)]
    if worst.real < -EIG_TOL:
        raise DesignError(
            f"pattern: Assumption 1 fails: A0 has an eigenvalue with negative real part "
            f"({worst.real:g})"
        )


def check_graphs(scenario: Scenario) -> tuple[float, ...]:
    """Assumption 2, proven; returns the proven lower bound on ``lambda_2`` of each graph.

    Raises
    ------
    DesignError
        ``"graphs[p]: Assumption 2 fails: the graph is not connected ..."`` when the computed
        ``lambda_2`` is at most ``CONNECTIVITY_TOL``; ``"graphs[p]: no proven lower bound on
        lambda_2 ..."`` when it is above but the certificate could not prove a positive bound.
    """
    lows = []
    for p, g in enumerate(scenario.graphs):
        lam = algebraic_connectivity(g)
        if lam <= CONNECTIVITY_TOL:
            raise DesignError(
                f"graphs[{p}]: Assumption 2 fails: the graph is not connected "
                f"(lambda_2 = {lam:.3g})"
            )
        low = lambda2_lower_bound(g)
        if not low > 0:
            raise DesignError(
                f"graphs[{p}]: no proven lower bound on lambda_2 (computed lambda_2 = "
                f"{lam:.3g}; the inertia certificate failed at every shift), so neither "
                "Assumption 2 nor Lemma 1's bound is proven"
            )
        lows.append(low)
    return tuple(lows)


def check_assumptions(scenario: Scenario) -> AssumptionReport:
    """Check Assumptions 1-3 for a scenario.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    AssumptionReport

    Raises
    ------
    DesignError
        ``"pattern: Assumption 1 fails: ..."``, ``"graphs[p]: Assumption 2 fails: ..."`` or
        ``"<agent>: the regulator equations have no (nonnegative) solution ..."``
        (Assumption 3), for the first agent of the offending type.
    """
    check_pattern(scenario.pattern)
    lows = check_graphs(scenario)
    lams = tuple(algebraic_connectivity(g) for g in scenario.graphs)
    types = tuple(tuple(g) for g in scenario.agent_types())
    reg = tuple(solve_regulator(scenario.agents[g[0]], scenario.pattern) for g in types)
    return AssumptionReport(lambda2=lams, types=types, regulator=reg, lambda2_lower=lows)
