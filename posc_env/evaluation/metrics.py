"""Scores of recorded episodes (:class:`~posc_env.evaluation.rollout.Rollout`).

:data:`EPISODE_METRICS` is the one table of per-episode scores: :func:`summary` reports every
entry under ``"scores"`` and the benchmark (``python -m baselines.compare``) makes a column of
each, aggregated over episodes by the entry's ``statistic``. A new metric is one more entry.

Integrals over sampled signals use the trapezoidal rule on the sample grid (error O(dt^2) for
smooth signals), except the control effort, which is exact for zero-order-hold inputs
(``sum_k ||u_k||^2 dt``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from posc_env.errors import ValidationError
from posc_env.evaluation.rollout import Rollout
from posc_env.validation import Array


def _trapz(values: Array, t: Array) -> Array:
    """Trapezoidal integral along axis 0."""
    if len(t) < 2:
        return np.zeros(values.shape[1:])
    return np.trapezoid(values, t, axis=0)


def integral_squared_error(r: Rollout) -> Array:
    """``∫ ||e_i||^2 dt`` per agent, shape (N,)."""
    return _trapz((r.e**2).sum(axis=2), r.t)


def final_abs_error(r: Rollout) -> Array:
    """``||e_i(T)||`` per agent."""
    return np.linalg.norm(r.e[-1], axis=1)


def rms_error_tail(r: Rollout, fraction: float = 0.1) -> Array:
    """RMS of ``||e_i||`` over the last ``fraction`` of the horizon, per agent."""
    T = r.t[-1]
    mask = r.t >= T - fraction * T - 1e-12
    return np.sqrt((r.e[mask] ** 2).sum(axis=2).mean(axis=0))


def disagreement(r: Rollout) -> Array:
    """``max_ij ||y_i - y_j||_inf`` at every sample, shape (K+1,)."""
    return (r.y.max(axis=1) - r.y.min(axis=1)).max(axis=1)


def positivity(r: Rollout, tol: float = 1e-9) -> dict[str, Any]:
    """Steps that end with a component below ``-tol``, and the most negative value seen."""
    neg = (r.x[1:] < -tol).any(axis=1)
    return {
        "violating_steps": int(neg.sum()),
        "steps": len(neg),
        "violation_rate": float(neg.mean()) if len(neg) else 0.0,
        "min_state": float(r.x.min()),
    }


def control_effort(r: Rollout) -> Array:
    """``∫ ||u_i||^2 dt`` per agent (exact for held inputs)."""
    sq = r.u**2 * r.dt
    return np.add.reduceat(sq.sum(axis=0), r.u_start[:-1]) if len(sq) else np.zeros(len(r.agents))


def l2_gain(disturbed: Rollout, undisturbed: Rollout) -> dict[str, Any]:
    """Empirical L2 gain ``sqrt(∫||e_d - e_0||^2 / ∫||d||^2)`` per agent and overall.

    Both rollouts must share the time grid and initial state (same seed and options, one with
    the disturbance, one without); since the loop is linear, ``e_d - e_0`` is exactly the
    disturbance's contribution to the error.
    """
    if disturbed.t.shape != undisturbed.t.shape or not np.allclose(disturbed.t, undisturbed.t):
        raise ValidationError("l2_gain: the two rollouts have different time grids")
    if not np.allclose(disturbed.x[0], undisturbed.x[0]):
        raise ValidationError("l2_gain: the two rollouts start from different initial states")
    d2 = float(_trapz((disturbed.d**2).sum(axis=1), disturbed.t))
    if d2 <= 0:
        raise ValidationError("l2_gain: the disturbed rollout has ∫||d||^2 = 0")
    diff = _trapz(((disturbed.e - undisturbed.e) ** 2).sum(axis=2), disturbed.t)
    return {
        "per_agent": np.sqrt(diff / d2),
        "overall": float(np.sqrt(diff.max() / d2)),
        "int_d2": d2,
    }


@dataclass(frozen=True)
class Metric:
    """One per-episode score: ``score(rollout) -> float``, shown under ``header`` with
    ``fmt``, aggregated over episodes by ``statistic`` (``"mean"``, ``"min"``, ``"max"``)."""

    key: str
    header: str
    fmt: str
    statistic: str
    score: Callable[[Rollout], float]


def _ise_total(r: Rollout) -> float:
    return float(integral_squared_error(r).sum())


def _final_rms(r: Rollout) -> float:
    return float(np.sqrt(np.mean(np.square(rms_error_tail(r)))))


def _max_disagreement(r: Rollout) -> float:
    return float(disagreement(r).max())


def _violation_pct(r: Rollout) -> float:
    return 100.0 * positivity(r)["violation_rate"]


def _min_state(r: Rollout) -> float:
    return positivity(r)["min_state"]


def _effort_total(r: Rollout) -> float:
    return float(np.sum(control_effort(r)))


#: The per-episode scores of :func:`summary` and of the benchmark's columns, in column order.
EPISODE_METRICS: tuple[Metric, ...] = (
    Metric("ise", "∫‖e‖² dt", "{:.4g}", "mean", _ise_total),
    Metric("final_rms", "final RMS ‖e‖", "{:.3g}", "mean", _final_rms),
    Metric("max_disagreement", "max disagreement", "{:.3g}", "mean", _max_disagreement),
    Metric("viol_pct", "violations %", "{:.3g}", "mean", _violation_pct),
    Metric("min_x", "min x (worst)", "{:.3g}", "min", _min_state),
    Metric("effort", "∫‖u‖² dt", "{:.4g}", "mean", _effort_total),
)


def scores(r: Rollout) -> dict[str, float]:
    """Every :data:`EPISODE_METRICS` score of one rollout, by key."""
    return {m.key: m.score(r) for m in EPISODE_METRICS}


def summary(r: Rollout, tol: float = 1e-9) -> dict[str, Any]:
    """All scores of one rollout as plain data (lists and floats); ``"scores"`` holds the
    :data:`EPISODE_METRICS`."""
    ise = integral_squared_error(r)
    dis = disagreement(r)
    return {
        "agents": r.agents,
        "horizon": float(r.t[-1]),
        "int_e2": ise.tolist(),
        "int_e2_total": float(ise.sum()),
        "final_abs_err": final_abs_error(r).tolist(),
        "rms_err_tail": rms_error_tail(r).tolist(),
        "max_disagreement": float(dis.max()),
        "final_disagreement": float(dis[-1]),
        "positivity": positivity(r, tol),
        "control_effort": control_effort(r).tolist(),
        "scores": scores(r),
    }
