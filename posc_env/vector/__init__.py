"""Batched copies of the env: :func:`vector_env`, the batched reference policy, an SB3 VecEnv.

- :mod:`posc_env.vector.env` -- :func:`vector_env` / :class:`VectorPositiveConsensusEnv`;
- :mod:`posc_env.vector.policy` -- :class:`BatchedReferencePolicy` (needs the 'control' extra);
- :mod:`posc_env.vector.sb3` -- :func:`sb3_vec_env` (needs the 'rl' extra).

The last two are imported on first use.
"""

from __future__ import annotations

from typing import Any

from .env import VectorPositiveConsensusEnv, vector_env

__all__ = ["BatchedReferencePolicy", "VectorPositiveConsensusEnv", "sb3_vec_env", "vector_env"]

_LAZY = {
    "BatchedReferencePolicy": "posc_env.vector.policy",
    "sb3_vec_env": "posc_env.vector.sb3",
    "VectorSharedVecEnv": "posc_env.vector.sb3",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
