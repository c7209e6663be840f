"""Data types of a controller design: per-agent gains with their certificate.

Shared by the design functions (:mod:`posc_env.control`), the reference policy and the
continuous-time closed-loop simulator. A :class:`Design` is only ever built from gains that
passed verification (:mod:`posc_env.control.verification`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posc_env.validation import Array


@dataclass(frozen=True)
class Certificate:
    """Evidence that one agent's gains do what the paper's proofs need.

    Attributes
    ----------
    Q : (n, n) ndarray or None
        Diagonal ``Q_i > 0`` of Theorem 1 / Corollary 1 (None for gains not from an LMI).
    P : (n, n) ndarray or None
        Diagonal ``P_i > 0`` of Theorem 2 (output feedback only).
    margins : dict of str to float
        Named slacks of every verified condition, each >= 0 when it holds (e.g. the largest
        eigenvalue of an LMI's left side, negated; the smallest off-diagonal entry of a Metzler
        matrix; the Hurwitz decay rate).
    l2_gain : float or None
        Zero-frequency gain from d to e_i of the *whole* tracking loop (for output feedback
        including the observer-error path), which for positive systems equals its L2 gain.
        None when the agent has no disturbance input channel to measure.
    gamma : float or None
        The level the design was asked for; ``l2_gain <= gamma`` was checked when not None.
    notes : list of str
        Anything a user should know (e.g. "inequalities hold but the whole loop's gain ...").
    """

    Q: Array | None
    P: Array | None
    margins: dict[str, float]
    l2_gain: float | None
    gamma: float | None
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class AgentGains:
    """Regulator solution and gains of one agent.

    ``u_i = K1 x_i + K2 w_i`` (state feedback) or ``u_i = K1 xi_i + K2 w_i`` with the observer
    ``xi_i' = (A_i - K3 C_i) xi_i + B_i u_i + K3 y_i`` (output feedback).

    Shapes: X (n, n0), U (m, n0), K1 (m, n), K2 (m, n0), K3 (n, l) or None.
    """

    name: str
    X: Array
    U: Array
    K1: Array
    K2: Array
    K3: Array | None
    certificate: Certificate


@dataclass(frozen=True)
class Design:
    """A verified distributed controller for a whole scenario.

    Attributes
    ----------
    feedback : {"state", "output"}
    source : {"designed", "published"}
    gamma : float or None
    mu : float
        Generator gain (checked against Lemma 1).
    agents : dict of str to AgentGains
        In the scenario's agent order.
    info : dict
        Extra data (lambda_2 of each graph, the Lemma 1 bound, solve times, ...).
    """

    feedback: str
    source: str
    gamma: float | None
    mu: float
    agents: dict[str, AgentGains]
    info: dict[str, Any] = field(default_factory=dict)

    def stacked(self, key: str) -> list[Array]:
        """The matrices ``key`` ("K1", "K2", "K3", "X", "U") of every agent, in order."""
        return [np.asarray(getattr(g, key)) for g in self.agents.values()]
