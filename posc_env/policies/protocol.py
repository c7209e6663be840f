"""The policy contract every posc_env policy follows, and the helper that implements it.

A policy is anything with stable-baselines3's ``predict`` lifted to the ParallelEnv's dicts
(:class:`PolicyPredictor`, the shape of SB3's ``common.type_aliases.PolicyPredictor``):
the reference controller, the heuristics, learned agents. :func:`posc_env.rollout` and the
benchmark call every policy that way.

A new per-agent rule needs no plumbing: subclass :class:`DictPolicy` and write
``act(agent, observation) -> action``::

    class Proportional(DictPolicy):
        def act(self, agent, observation):
            return -0.1 * observation[: self.input_size[agent]]

    policy = Proportional(env)
    actions, _ = policy.predict(observations)
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from posc_env.errors import ValidationError
from posc_env.validation import Array

__all__ = ["DictPolicy", "PolicyPredictor"]


@runtime_checkable
class PolicyPredictor(Protocol):
    """``predict(observation, state, episode_start, deterministic) -> (action, state)`` on the
    ParallelEnv's ``{agent: array}`` dicts (stable-baselines3's convention)."""

    def predict(
        self,
        observation: dict[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, Array], Any]: ...


class DictPolicy:
    """A stateless per-agent policy: subclasses write :meth:`act`; ``predict`` checks the
    observations and calls it for every agent present.

    Parameters
    ----------
    env : PositiveConsensusEnv
        Gives the agents' names (``agents``) and input sizes (``input_size[agent]``).
    """

    def __init__(self, env: Any) -> None:
        if not hasattr(env, "possible_agents") or not hasattr(env, "action_space"):
            raise ValidationError(
                f"expected a posc_env ParallelEnv (posc_env.parallel_env(...)); "
                f"found {type(env).__name__}"
            )
        self.agents = list(env.possible_agents)
        self.input_size = {a: int(env.action_space(a).shape[0]) for a in self.agents}

    def act(self, agent: str, observation: Array) -> Array:
        """Agent ``agent``'s action (m_i,) from its observation (float64)."""
        raise NotImplementedError(f"{type(self).__name__} must define act(agent, observation)")

    def predict(
        self,
        observation: dict[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, Array], Any]:
        """Actions of every agent in ``observation`` (SB3's convention; no recurrent state)."""
        if not isinstance(observation, dict):
            raise ValidationError(
                f"observations must be a mapping agent -> array; found {type(observation).__name__}"
            )
        unknown = [a for a in observation if a not in self.input_size]
        if unknown:
            raise ValidationError(f"observations: unknown agent(s) {unknown}")
        return {
            a: self.act(a, np.asarray(obs, dtype=np.float64)) for a, obs in observation.items()
        }, None

    def __call__(self, observation: dict[str, Any]) -> dict[str, Array]:
        return self.predict(observation)[0]
