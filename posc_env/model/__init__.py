"""The model: plain data and exact maths of the problem, no PettingZoo and no RL.

- :mod:`posc_env.model.systems` -- :class:`Agent`, :class:`Pattern`, checked at construction;
- :mod:`posc_env.model.topology` -- :class:`Graph`, switching signals and their schedules;
- :mod:`posc_env.model.connectivity` -- ``lambda_2`` of a Laplacian and its proven lower bound;
- :mod:`posc_env.model.disturbance` -- the disturbance presets ``d(t) >= 0`` and user callables;
- :mod:`posc_env.model.scenario` -- :class:`Scenario`: one problem instance;
- :mod:`posc_env.model.discretisation` -- exact zero-order-hold discretisation.
"""

from __future__ import annotations

from posc_env.model.scenario import Scenario
from posc_env.model.systems import Agent, Pattern
from posc_env.model.topology import Graph

__all__ = ["Agent", "Graph", "Pattern", "Scenario"]
