"""Worst-case search for a policy's empirical L2 gain from ``d`` to ``e``.

The empirical gain of one disturbance is measured with *paired* rollouts
(:func:`posc_env.evaluation.metrics.l2_gain`): the same env seed (initial state, switching
schedule) once
with the disturbance and once without, so that ``e_d - e_0`` is exactly the disturbance's
contribution for a linear loop, and ``gain = sqrt(max_i ∫||e_d,i - e_0,i||^2 / ∫||d||^2)``.

The search runs over parametrised families of nonnegative disturbances: every preset of
:data:`posc_env.model.disturbance.PRESETS` whose class declares a search box
(:meth:`~posc_env.model.disturbance.Disturbance.search_box`, with its member specs from
``search_spec``), integrated exactly by the env. Today: ``step`` (onset), ``pulse`` (width,
duty), ``abs_sin`` (frequency) and ``noise`` (hold time); each class's ``search_box`` docstring
gives its box. A new preset joins the search by declaring its box, with no table here.
(``T`` the horizon. Levels are left out on purpose: the loop is linear in ``d``, so the gain does
not depend on them.) Every family is first evaluated on a grid, then its best point is refined
by a bounded Nelder--Mead search (:func:`scipy.optimize.minimize`) over the same box with a
budget of evaluations.

For a positive loop the L2 gain equals the zero-frequency gain (the certificate of
:func:`posc_env.control.design`), approached by slow or constant inputs: a step from ``t = 0``
over a long horizon is the worst case, and every empirical value stays below the certified one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from posc_env.errors import ValidationError
from posc_env.evaluation import metrics
from posc_env.evaluation.rollout import rollout
from posc_env.model.disturbance import PRESETS

#: The searched families: every disturbance preset that declares a search box.
FAMILIES = tuple(k for k, cls in PRESETS.items() if cls.search_box(1.0, 1.0) is not None)


@dataclass(frozen=True)
class GainEvaluation:
    """One disturbance and the empirical gain it produced.

    Attributes
    ----------
    family : str
    params : dict of str to float
    spec : dict
        The disturbance spec (for ``parallel_env(disturbance=...)``).
    gain : float
        Worst agent's empirical gain.
    per_agent : (N,) ndarray
    """

    family: str
    params: dict[str, float]
    spec: dict[str, Any]
    gain: float
    per_agent: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class WorstCase:
    """Result of :func:`worst_case_gain`.

    Attributes
    ----------
    best : GainEvaluation
        The largest gain found.
    by_family : dict of str to GainEvaluation
        The largest gain found in each family.
    evaluations : list of GainEvaluation
        Every disturbance tried, in order.
    """

    best: GainEvaluation
    by_family: dict[str, GainEvaluation]
    evaluations: list[GainEvaluation]


def _grid(box: dict[str, tuple[float, float, bool]], points: int) -> list[dict[str, float]]:
    axes = []
    for lo, hi, log in box.values():
        axes.append(np.geomspace(lo, hi, points) if log else np.linspace(lo, hi, points))
    mesh = np.meshgrid(*axes, indexing="ij")
    keys = list(box)
    return [
        {k: float(m.ravel()[j]) for k, m in zip(keys, mesh, strict=True)}
        for j in range(mesh[0].size)
    ]


def worst_case_gain(
    env_kwargs: dict[str, Any],
    policy: Any,
    families: Sequence[str] = FAMILIES,
    seed: int = 0,
    grid_points: int = 5,
    refine_evaluations: int = 12,
) -> WorstCase:
    """Search the disturbance families for the largest empirical L2 gain of a policy.

    Parameters
    ----------
    env_kwargs : dict
        Keyword arguments of :func:`posc_env.parallel_env` except ``disturbance``.
    policy : policy object or callable
        Any policy of :func:`posc_env.rollout`, built for the layout of
        ``parallel_env(**env_kwargs)`` (e.g. ``ReferencePolicy(parallel_env(**env_kwargs))``);
        it is built once and reused by every rollout, which only needs the same agents,
        spaces and ``dt``.
    families : sequence of str
        Any of ``"step"``, ``"pulse"``, ``"abs_sin"``, ``"noise"``.
    seed : int
        Env seed of every paired rollout (and the noise family's realisation).
    grid_points : int
        Grid points per parameter.
    refine_evaluations : int
        Nelder--Mead evaluations per family after the grid (0: grid only).

    Returns
    -------
    WorstCase
    """
    if not isinstance(env_kwargs, dict) or "disturbance" in env_kwargs:
        raise ValidationError(
            "worst_case_gain: env_kwargs must be a mapping of parallel_env arguments without "
            "'disturbance' (the search sets it)"
        )
    bad = [f for f in families if f not in FAMILIES]
    if bad or not families:
        raise ValidationError(
            f"worst_case_gain: families must be a non-empty subset of {FAMILIES}; found "
            f"{list(families)!r}"
        )
    from posc_env import parallel_env

    env0 = parallel_env(disturbance="none", **env_kwargs)
    r0 = rollout(env0, policy, seed=seed)
    dt, T = env0.dt, env0.dt * env0.max_cycles
    evaluations: list[GainEvaluation] = []

    def evaluate(family: str, p: dict[str, float]) -> float:
        spec = PRESETS[family].search_spec(p, seed)
        env = parallel_env(disturbance=spec, **env_kwargs)
        rd = rollout(env, policy, seed=seed)
        g = metrics.l2_gain(rd, r0)
        evaluations.append(GainEvaluation(family, dict(p), spec, g["overall"], g["per_agent"]))
        return g["overall"]

    by_family = {}
    for family in families:
        box = PRESETS[family].search_box(dt, T)
        start = len(evaluations)
        for p in _grid(box, grid_points):
            evaluate(family, p)
        best = max(evaluations[start:], key=lambda e: e.gain)
        if refine_evaluations > 0:
            keys = list(box)

            def to_params(z: np.ndarray, keys: list[str] = keys, box: Any = box) -> dict:
                out = {}
                for k, v in zip(keys, z, strict=True):
                    lo, hi, log = box[k]
                    v = float(np.clip(v, np.log(lo) if log else lo, np.log(hi) if log else hi))
                    out[k] = float(np.exp(v)) if log else v
                return out

            z0 = [np.log(best.params[k]) if box[k][2] else best.params[k] for k in keys]
            bounds = [(np.log(lo), np.log(hi)) if log else (lo, hi) for lo, hi, log in box.values()]
            minimize(
                lambda z, f=family, tp=to_params: -evaluate(f, tp(z)),
                z0,
                method="Nelder-Mead",
                bounds=bounds,
                options={"maxfev": refine_evaluations, "xatol": 1e-3, "fatol": 1e-6},
            )
        by_family[family] = max(evaluations[start:], key=lambda e: e.gain)
    best_all = max(by_family.values(), key=lambda e: e.gain)
    return WorstCase(best=best_all, by_family=by_family, evaluations=evaluations)
