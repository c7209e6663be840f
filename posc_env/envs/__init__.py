"""The env views of the one simulator (:mod:`posc_env.sim`), and what surrounds them.

- :mod:`posc_env.envs.parallel` -- :class:`PositiveConsensusEnv`, the PettingZoo ParallelEnv
  (one copy of the simulator, seen as dicts; the AEC env is ``parallel_to_aec`` of it);
- :mod:`posc_env.envs.vector` -- :func:`vector_env`: E copies seen as arrays, same-step autoreset;
- :mod:`posc_env.envs.configs` -- named env configs (``make("bench-v0")``);
- :mod:`posc_env.envs.render` -- pictures of an episode, GIF/MP4 export.
"""

from __future__ import annotations

from posc_env.envs.parallel import PositiveConsensusEnv
from posc_env.envs.vector import VectorPositiveConsensusEnv, vector_env

__all__ = ["PositiveConsensusEnv", "VectorPositiveConsensusEnv", "vector_env"]
