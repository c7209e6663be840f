"""Evaluation: recorded episodes and what is computed from them.

- :mod:`posc_env.evaluation.rollout` -- :func:`rollout`: one episode recorded as arrays;
- :mod:`posc_env.evaluation.metrics` -- integral errors, the L2 gain, positivity, effort;
- :mod:`posc_env.evaluation.worst_case` -- a worst-case disturbance search for the L2 gain;
- :mod:`posc_env.evaluation.suite` -- the task suite ``posc-suite-v0`` and normalised scores;
- :mod:`posc_env.evaluation.closed_loop` -- the continuous-time loop at ODE-solver accuracy;
- :mod:`posc_env.evaluation.reproduction` -- ``python -m posc_env.evaluation.reproduction``:
  the paper's figures and table regenerated.
"""

from __future__ import annotations

from posc_env.evaluation.rollout import Rollout, rollout

__all__ = ["Rollout", "rollout"]
