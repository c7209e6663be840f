"""Safety: the positivity shield.

- :mod:`posc_env.safety.shield` -- :class:`PositivityShield`, the projection: the closest action
  in the box that keeps the next sampled state nonnegative for every nonnegative disturbance;
- :mod:`posc_env.safety.wrappers` -- :func:`positivity_shield`, the wrapper for the parallel and
  vector envs (also ``posc_env.positivity_shield``).
"""

from __future__ import annotations

from posc_env.safety.shield import PositivityShield, ShieldResult
from posc_env.safety.wrappers import positivity_shield

__all__ = ["PositivityShield", "ShieldResult", "positivity_shield"]
