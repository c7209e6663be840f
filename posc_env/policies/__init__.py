"""Policies: the contract (:class:`PolicyPredictor`, :class:`DictPolicy`) and the heuristics.

- :mod:`posc_env.policies.protocol` -- the ``predict`` contract and a helper for per-agent rules;
- :mod:`posc_env.policies.heuristics` -- :class:`ZeroPolicy`, :class:`ConsensusPolicy`;
- the certified reference controller is :class:`posc_env.policies.reference.ReferencePolicy` (needs
  the ``control`` extra), learned agents are :mod:`posc_env.rl.sb3`'s.
"""

from __future__ import annotations

from posc_env.policies.heuristics import CONSENSUS_GAIN, ConsensusPolicy, ZeroPolicy
from posc_env.policies.protocol import DictPolicy, PolicyPredictor

__all__ = ["CONSENSUS_GAIN", "ConsensusPolicy", "DictPolicy", "PolicyPredictor", "ZeroPolicy"]
