"""Uncertain plants: random multiplicative perturbations of a scenario's agent matrices.

:func:`perturb` draws every nonzero entry of every agent's ``A``, ``B``, ``C`` and ``D`` as

    M'[j, k] = M[j, k] * (1 + rel * r_jk),   r_jk ~ uniform(-1, 1) independent,

from one ``np.random.default_rng(seed)`` (agents in order, then A, B, C, D, entries row by row).
With ``0 <= rel < 1`` every factor is positive, so

- the sparsity pattern is kept (zero entries stay exactly zero: an integrator ``A[j, j] = 0``
  stays an integrator, a missing coupling stays missing);
- every entry keeps its sign: off-diagonal entries of ``A`` and all of ``B``, ``C``, ``D`` stay
  nonnegative, so ``A'`` is Metzler and the plant positive. The *diagonal* of ``A``, which may
  be negative (a decay rate) or positive, is perturbed in the same relative way and keeps its
  sign; it can therefore move by up to ``rel`` of its size in either direction, which changes
  stability margins (a perturbed open-loop ``A'`` may be Hurwitz where ``A`` was not or the
  other way round; nothing is re-checked beyond positivity, on purpose: this is a robustness
  test of a controller designed on the nominal model).

Agents of identical nominal type (the same ``A, B, C, D``) get *independent* draws, so a
perturbed scenario is as heterogeneous as it can be (every agent its own plant). Agent names,
the pattern, the graphs, the switching signal, the disturbance, ``mu``, ``w0``, ``x0_range``
and ``gamma`` are unchanged; the published design data are dropped (they describe the nominal
plants) and the name becomes ``"<name>+perturb(rel=..., seed=...)"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from posc_env.errors import ValidationError
from posc_env.model.scenario import Scenario
from posc_env.model.systems import Agent
from posc_env.validation import check_real_scalar


def perturb(scenario: Scenario, rel: float, seed: int | None = None) -> Scenario:
    """A copy of ``scenario`` with every agent's plant drawn within ``±rel`` of the nominal.

    Parameters
    ----------
    scenario : Scenario
        The nominal scenario.
    rel : float
        Relative size of the perturbation, ``0 <= rel < 1`` (0 returns equal plants).
    seed : int, optional
        Seed of the only random generator used (None: fresh entropy).

    Returns
    -------
    Scenario
        Same agents' names and sizes, same pattern, graphs, switching, disturbance, ``mu``,
        ``w0``; perturbed ``A_i, B_i, C_i, D_i`` (module docstring).

    Raises
    ------
    ValidationError
        For a ``rel`` outside ``[0, 1)``, a bad seed or a ``scenario`` that is not a Scenario.
    """
    if not isinstance(scenario, Scenario):
        raise ValidationError(
            f"perturb: scenario must be a Scenario; found {type(scenario).__name__}"
        )
    r = check_real_scalar(rel, "rel", "perturb")
    if not 0.0 <= r < 1.0:
        raise ValidationError(
            f"perturb: rel must satisfy 0 <= rel < 1 (a factor 1 - rel <= 0 could flip signs); "
            f"found {rel!r}"
        )
    if seed is not None and (
        isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0
    ):
        raise ValidationError(
            f"perturb: seed must be a nonnegative integer or None; found {seed!r}"
        )
    rng = np.random.default_rng(seed)
    agents = []
    for a in scenario.agents:
        mats: dict[str, Any] = {}
        for key in ("A", "B", "C", "D"):
            M = getattr(a, key)
            mats[key] = M * (1.0 + r * rng.uniform(-1.0, 1.0, size=M.shape))
        agents.append(Agent(a.name, **mats))
    return scenario.replace(
        agents=agents,
        published=None,
        name=f"{scenario.name}+perturb(rel={r:g}, seed={seed})",
    )
