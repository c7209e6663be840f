"""The one simulator behind every env view, and what it is built from.

- :mod:`posc_env.sim.config` -- :func:`make_config`: the env's keyword arguments, checked once;
- :mod:`posc_env.sim.layout` -- what each agent observes, and the spaces;
- :mod:`posc_env.sim.options` -- seeds and reset options, one rule for every view;
- :mod:`posc_env.sim.simulator` -- :class:`Simulator`: E copies stepped exactly in batched
  numpy (``parallel_env`` is one copy of it, ``vector_env`` E copies);
- :mod:`posc_env.sim.buffers` -- reuse of large per-step arrays once unreferenced.
"""

from __future__ import annotations

from posc_env.sim.config import EnvConfig, make_config
from posc_env.sim.layout import Layout
from posc_env.sim.simulator import Simulator

__all__ = ["EnvConfig", "Layout", "Simulator", "make_config"]
