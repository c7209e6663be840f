"""A stable-baselines3 ``VecEnv`` over all agents of one or more vector_envs (needs 'rl')."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from posc_env.envs.vector import VectorPositiveConsensusEnv
from posc_env.errors import ValidationError
from posc_env.rl.sb3 import SharedLayout, VecEnv, check_action_scale, checked_actions, slot_seeds
from posc_env.validation import Array, check_positive_scalar

__all__ = ["VectorSharedVecEnv", "sb3_vec_env"]


def sb3_vec_env(venvs: Any, action_scale: float | None = None, reward_scale: float = 1.0) -> Any:
    """A stable-baselines3 ``VecEnv`` whose slots are all agents of one or more vector_envs.

    The batched twin of :class:`posc_env.rl.sb3.SharedPolicyVecEnv` (same observations: parts
    padded to common offsets and a one-hot agent id, :class:`posc_env.rl.sb3.SharedLayout`; same
    actions in ``[-1, 1]`` times ``action_scale``; same ``dones``, ``terminal_observation``,
    ``TimeLimit.truncated`` and ``episode`` infos), stepping all copies in one batched step.
    Slot ``c * N + i`` is agent i of copy c, the copies of ``venvs[0]`` first.

    Parameters
    ----------
    venvs : VectorPositiveConsensusEnv or sequence of them
        Several vector_envs (e.g. one per disturbance) must have the same layout. Wrapped ones
        work too: ``sb3_vec_env(positivity_shield(vector_env(64)))`` trains behind the
        positivity shield (its counters in ``venvs[0].stats``).
    action_scale : float, optional
        Input that the action 1.0 stands for; default the env's ``action_bound``.
    reward_scale : float
        The learner gets ``reward_scale * r``; logged episode returns stay in env units.

    Notes
    -----
    ``seed(s)`` seeds copy c with ``s + c`` at the next ``reset()``. Per-slot infos hold only
    the SB3 keys above (not the env's ``x``, ``y``, ...): read those from the vector_env.
    """
    return VectorSharedVecEnv(venvs, action_scale=action_scale, reward_scale=reward_scale)


def _is_vector_env(v: Any) -> bool:
    """A vector_env, bare or wrapped (a wrapper forwards ``unwrapped``)."""
    return isinstance(getattr(v, "unwrapped", None), VectorPositiveConsensusEnv)


class VectorSharedVecEnv(VecEnv):
    """See :func:`sb3_vec_env`."""

    def __init__(
        self, venvs: Any, action_scale: float | None = None, reward_scale: float = 1.0
    ) -> None:
        if _is_vector_env(venvs):
            venvs = [venvs]
        if not isinstance(venvs, Sequence) or not venvs:
            raise ValidationError("sb3_vec_env: venvs must be a vector_env or a list of them")
        for k, v in enumerate(venvs):
            if not _is_vector_env(v):
                raise ValidationError(
                    f"sb3_vec_env venvs[{k}]: expected a vector_env (possibly wrapped, e.g. by "
                    f"positivity_shield); found {type(v).__name__}"
                )
        self.venvs = list(venvs)
        self.layout = lay = SharedLayout.from_env(self.venvs[0].env)
        for k, v in enumerate(self.venvs[1:], start=1):
            if not SharedLayout.from_env(v.env).same_as(lay):
                raise ValidationError(
                    f"sb3_vec_env venvs[{k}]: agents or spaces differ from venvs[0]"
                )
        self.action_scale = check_action_scale(action_scale, self.venvs[0].env)
        self.reward_scale = check_positive_scalar(reward_scale, "reward_scale")
        N = self.n_agents = len(lay.agents)
        self.n_copies = sum(v.num_envs for v in self.venvs)
        self._offsets = np.cumsum([0] + [v.num_envs for v in self.venvs])
        super().__init__(self.n_copies * N, lay.observation_space, lay.action_space)
        # Padded vector_env entries -> shared-layout entries, for one copy (flattened).
        D, sd = self.venvs[0].obs_dim, lay.obs_dim
        src = np.concatenate([i * D + s for i, s in enumerate(lay.src)])
        dst = np.concatenate([i * sd + d[:-1] for i, d in enumerate(lay.dst)])
        self._src, self._dst = src, dst
        self._onehot = np.array([i * sd + d[-1] for i, d in enumerate(lay.dst)])
        self._ret = np.zeros(self.num_envs)
        self._len = np.zeros(self.n_copies, dtype=int)
        self._t0 = time.perf_counter()
        self._actions: Array | None = None

    def _encode(self, obs: Array) -> Array:
        E = obs.shape[0]
        out = np.zeros((E, self.n_agents * self.layout.obs_dim), dtype=np.float32)
        out[:, self._dst] = obs.reshape(E, -1)[:, self._src]
        out[:, self._onehot] = 1.0
        return out.reshape(E * self.n_agents, self.layout.obs_dim)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seeds = slot_seeds(seed, self.num_envs, self.n_agents)
        return self._seeds

    def reset(self) -> Array:
        N = self.n_agents
        parts = []
        for v, off in zip(self.venvs, self._offsets, strict=False):
            slots = [(off + c) * N for c in range(v.num_envs)]
            seeds = [self._seeds[k] for k in slots]
            opts = [self._options[k] or None for k in slots]
            obs, _ = v.reset(
                seed=seeds if any(s is not None for s in seeds) else None,
                options=opts if any(o is not None for o in opts) else None,
            )
            parts.append(self._encode(obs))
        self._ret[:] = 0.0
        self._len[:] = 0
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(parts) if len(parts) > 1 else parts[0]

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = checked_actions(actions, self.num_envs, self.layout.act_dim, "sb3_vec_env")

    def step_wait(self) -> tuple[Array, Array, Array, list[dict[str, Any]]]:
        if self._actions is None:
            raise ValidationError("sb3_vec_env: step_wait() called before step_async()")
        N, A = self.n_agents, self.layout.act_dim
        acts = np.clip(np.asarray(self._actions, dtype=np.float64), -1.0, 1.0)
        acts *= self.action_scale
        obs_parts, rews, dones = [], [], []
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for v, off in zip(self.venvs, self._offsets, strict=False):
            E = v.num_envs
            a = acts[off * N : (off + E) * N].reshape(E, N, A)
            obs, rew, term, trunc, vinfo = v.step(a)
            obs_parts.append(self._encode(obs))
            r = rew.reshape(-1)
            rews.append(r)
            sl = slice(off * N, (off + E) * N)
            self._ret[sl] += r
            self._len[off : off + E] += 1
            ended = term.any(axis=1) | trunc.any(axis=1)
            dones.append(np.repeat(ended, N))
            if ended.any():
                last = self._encode(vinfo["final_obs"])
                elapsed = round(time.perf_counter() - self._t0, 6)
                for c in np.flatnonzero(ended):
                    truncated = bool(trunc[c].any() and not term[c].any())
                    g = off + c
                    for i in range(N):
                        k = g * N + i
                        infos[k] = {
                            "terminal_observation": last[c * N + i],
                            "TimeLimit.truncated": truncated,
                            "episode": {
                                "r": float(self._ret[k]),
                                "l": int(self._len[g]),
                                "t": elapsed,
                            },
                        }
                    self._ret[g * N : (g + 1) * N] = 0.0
                    self._len[g] = 0
        self._actions = None
        rew_all = np.concatenate(rews).astype(np.float32)
        if self.reward_scale != 1.0:
            rew_all *= self.reward_scale
        obs_all = np.concatenate(obs_parts) if len(obs_parts) > 1 else obs_parts[0]
        return obs_all, rew_all, np.concatenate(dones), infos

    def close(self) -> None:
        for v in self.venvs:
            v.close()

    def _copy_of(self, k: int) -> VectorPositiveConsensusEnv:
        c = k // self.n_agents
        g = int(np.searchsorted(self._offsets, c, side="right") - 1)
        return self.venvs[g]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        out = []
        for k in self._get_indices(indices):
            v = self._copy_of(k)
            out.append(
                getattr(v, attr_name) if hasattr(v, attr_name) else getattr(v.env, attr_name)
            )
        return out

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for k in self._get_indices(indices):
            setattr(self._copy_of(k), attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        return [
            getattr(self._copy_of(k).env, method_name)(*method_args, **method_kwargs)
            for k in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
