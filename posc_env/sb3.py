"""stable-baselines3 adapters for :class:`~posc_env.env.PositiveConsensusEnv`.

SuperSuit's vector path needs one observation and one action space for all agents, which this
env does not have (observation sizes 8 and 7, action sizes m_i). This module has two ways in:

**Parameter sharing** -- :class:`SharedPolicyVecEnv`. Every agent of every env copy is one
sub-env slot of an SB3 ``VecEnv`` (``num_envs = n_copies * N``), so one network acts for all
agents. Observations are padded *part by part* (see :class:`SharedLayout`): the own state, the
generator state, ``C0 w_i``, the neighbourhood term and the degree each sit at the same offset
for every agent, zeros fill the unused entries, and a one-hot agent id is appended. Actions are
``Box(-1, 1, (max m_i,))``; agent i uses the first m_i entries times ``action_scale`` (the
rest are ignored). :class:`SharedPolicy` turns a trained model back into a dict-API policy.

**Independent learners** -- :class:`AgentView`. A ``gymnasium.Env`` that is one agent's view of
the ParallelEnv: its own observation, its own action space ``Box(-1, 1, (m_i,))``, its own
reward; the other agents are driven by the policies handed to it (:meth:`AgentView.set_others`;
zero input by default). ``train.ppo --mode independent`` trains one learner per agent in
rounds: agent i learns on its view while the others act with their current (frozen) learners.
:class:`IndependentPolicy` bundles the learners into one dict-API policy.

Episode ends follow SB3's ``VecEnv`` contract: when an episode ends (all agents at once),
``dones`` is true for every slot of that copy, ``infos[k]["terminal_observation"]`` holds the
last observation, ``infos[k]["TimeLimit.truncated"]`` is true for a time-limit end (the
``max_cycles`` truncation) and false for a termination (``positivity="terminate"``), and the
copy is reset automatically. ``infos[k]["episode"] = {"r", "l", "t"}`` (agent k's undiscounted
return, the episode length and the seconds since the VecEnv was made, as SB3's ``Monitor``
writes it) reaches SB3's logger as ``rollout/ep_rew_mean``, the mean *per-agent* return.
"""

from __future__ import annotations

import json
import pickle
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from .env import PositiveConsensusEnv
from .errors import ValidationError
from .validation import Array, check_positive_scalar

try:  # the adapters need stable-baselines3; the rest of posc_env does not
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "posc_env.sb3 needs stable-baselines3 and torch; install the 'rl' extra: "
        "pip install 'posc_env[rl]'"
    ) from exc

__all__ = [
    "AgentView",
    "IndependentPolicy",
    "ObsNormalizer",
    "SharedLayout",
    "SharedPolicy",
    "SharedPolicyVecEnv",
    "SingleAgentPolicy",
    "check_action_scale",
    "load_checkpoint",
]


def check_action_scale(action_scale: float | None, env: PositiveConsensusEnv) -> float:
    """``action_scale`` as a float in ``(0, env.action_bound]`` (None: the env's bound)."""
    if action_scale is None:
        return float(env.action_bound)
    try:
        s = float(action_scale)
    except (TypeError, ValueError):
        raise ValidationError(
            f"action_scale must be a positive number; found {action_scale!r}"
        ) from None
    if not np.isfinite(s) or s <= 0:
        raise ValidationError(f"action_scale must be a positive number; found {action_scale!r}")
    if s > env.action_bound:
        raise ValidationError(
            f"action_scale = {s:g} exceeds the env's action_bound = {env.action_bound:g}"
        )
    return s


def _check_env(env: Any, where: str) -> Any:
    """A posc_env ParallelEnv, bare or inside ParallelEnv wrappers (e.g. positivity_shield)."""
    if not isinstance(getattr(env, "unwrapped", None), PositiveConsensusEnv):
        raise ValidationError(
            f"{where}: expected a posc_env ParallelEnv (posc_env.parallel_env(...), possibly "
            f"wrapped, e.g. by positivity_shield); found {type(env).__name__}"
        )
    return env


# --- padding ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SharedLayout:
    """How per-agent observations/actions map to the padded, shared ones.

    Observation parts (``env.observation_layout``: own state or output, generator state,
    ``C0 w_i``, neighbourhood term, degree) are each padded with zeros to their largest size over
    the agents and laid out in that order; then a one-hot agent id of length N. Actions are padded
    to ``act_dim = max m_i``; agent i reads the first ``m_i`` entries.

    Attributes
    ----------
    agents : tuple of str
    obs_dim : int
        Length of a padded observation (parts plus N).
    act_dim : int
    act_sizes : tuple of int
        ``m_i`` per agent.
    """

    agents: tuple[str, ...]
    obs_dim: int
    act_dim: int
    act_sizes: tuple[int, ...]
    src: tuple[Array, ...]  # per agent: indices into its own observation
    dst: tuple[Array, ...]  # per agent: where they go in the padded vector

    @classmethod
    def from_env(cls, env: PositiveConsensusEnv) -> SharedLayout:
        agents = tuple(env.possible_agents)
        layouts = [env.observation_layout(a) for a in agents]
        keys = list(layouts[0])
        width = {k: max(lay[k].stop - lay[k].start for lay in layouts) for k in keys}
        offset, k0 = {}, 0
        for k in keys:
            offset[k] = k0
            k0 += width[k]
        N = len(agents)
        src, dst = [], []
        for i, lay in enumerate(layouts):
            s = np.concatenate([np.arange(lay[k].start, lay[k].stop) for k in keys])
            d = np.concatenate(
                [offset[k] + np.arange(lay[k].stop - lay[k].start) for k in keys]
                + [np.array([k0 + i])]
            )
            src.append(s)
            dst.append(d)
        m = tuple(int(env.action_space(a).shape[0]) for a in agents)
        return cls(agents, k0 + N, max(m), m, tuple(src), tuple(dst))

    def same_as(self, other: SharedLayout) -> bool:
        """Whether ``other`` pads the same agents the same way."""
        return (
            self.agents == other.agents
            and self.obs_dim == other.obs_dim
            and self.act_sizes == other.act_sizes
            and all(np.array_equal(a, b) for a, b in zip(self.src, other.src, strict=True))
            and all(np.array_equal(a, b) for a, b in zip(self.dst, other.dst, strict=True))
        )

    @property
    def observation_space(self) -> gymnasium.spaces.Box:
        return gymnasium.spaces.Box(-np.inf, np.inf, (self.obs_dim,), dtype=np.float32)

    @property
    def action_space(self) -> gymnasium.spaces.Box:
        return gymnasium.spaces.Box(-1.0, 1.0, (self.act_dim,), dtype=np.float32)

    def encode(self, observations: Mapping[str, Any], out: Array | None = None) -> Array:
        """Padded observations of all agents, shape (N, obs_dim), float32."""
        if out is None:
            out = np.zeros((len(self.agents), self.obs_dim), dtype=np.float32)
        for i, a in enumerate(self.agents):
            o = np.asarray(observations[a], dtype=np.float32).reshape(-1)
            out[i, self.dst[i][:-1]] = o[self.src[i]]
            out[i, self.dst[i][-1]] = 1.0
        return out

    def decode(self, actions: Array, scale: float) -> dict[str, Array]:
        """Env inputs from padded actions (N, act_dim) in [-1, 1]: ``scale * a[:m_i]``."""
        a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        return {ag: scale * a[i, : self.act_sizes[i]] for i, ag in enumerate(self.agents)}


# --- parameter sharing ----------------------------------------------------------------------------


def slot_seeds(seed: int | None, num_envs: int, n_agents: int) -> list[int]:
    """Seeds of every slot for the next reset: all agents of env copy c share ``seed + c``
    (``seed=None`` draws one fresh seed, as SB3's own VecEnvs do)."""
    if seed is None:
        seed = int(np.random.default_rng().integers(0, np.iinfo(np.uint32).max))
    return [seed + k // n_agents for k in range(num_envs)]


def checked_actions(actions: Any, num_envs: int, act_dim: int, who: str) -> Array:
    """``actions`` as an array of shape (num_envs, act_dim), or a ValidationError naming ``who``."""
    a = np.asarray(actions)
    if a.shape != (num_envs, act_dim):
        raise ValidationError(
            f"{who}: actions have shape {a.shape}; expected ({num_envs}, {act_dim})"
        )
    return a


class SharedPolicyVecEnv(VecEnv):
    """All agents of one or more env copies as the slots of one SB3 ``VecEnv``.

    Slot ``c * N + i`` is agent i of copy c. See the module docstring for the padding, the
    action scaling and the end-of-episode semantics.

    Parameters
    ----------
    envs : PositiveConsensusEnv or sequence of them
        The copies (they must share the scenario layout: same agents and spaces).
    action_scale : float, optional
        Input magnitude that the action 1.0 stands for; default the env's ``action_bound``.
    reward_scale : float
        The learner gets ``reward_scale * r``; ``infos[k]["episode"]["r"]`` stays in the env's
        units, so logged returns compare across scales.

    Notes
    -----
    ``seed(s)`` seeds copy c with ``s + c`` at the next ``reset()``; ``set_options`` takes one
    mapping for all copies or a list per slot (the first slot of each copy is used). After an
    automatic reset a copy continues its own random stream, so a run is reproducible from the
    seed.
    """

    def __init__(
        self,
        envs: PositiveConsensusEnv | Sequence[PositiveConsensusEnv],
        action_scale: float | None = None,
        reward_scale: float = 1.0,
    ) -> None:
        if isinstance(envs, PositiveConsensusEnv):
            envs = [envs]
        if not isinstance(envs, Sequence) or len(envs) == 0:
            raise ValidationError("SharedPolicyVecEnv: envs must be an env or a non-empty list")
        self.envs = [_check_env(e, f"SharedPolicyVecEnv envs[{k}]") for k, e in enumerate(envs)]
        self.layout = SharedLayout.from_env(self.envs[0])
        for k, e in enumerate(self.envs[1:], start=1):
            if not SharedLayout.from_env(e).same_as(self.layout):
                raise ValidationError(
                    f"SharedPolicyVecEnv envs[{k}]: agents or spaces differ from envs[0]"
                )
        self.action_scale = check_action_scale(action_scale, self.envs[0])
        self.reward_scale = check_positive_scalar(reward_scale, "reward_scale")
        self.n_agents = len(self.layout.agents)
        self.n_copies = len(self.envs)
        super().__init__(
            self.n_copies * self.n_agents, self.layout.observation_space, self.layout.action_space
        )
        N, C = self.n_agents, self.n_copies
        self._obs = np.zeros((C * N, self.layout.obs_dim), dtype=np.float32)
        self._ret = np.zeros(C * N)
        self._len = np.zeros(C, dtype=int)
        self._t0 = time.perf_counter()
        self._actions: Array | None = None

    # --- VecEnv API ---------------------------------------------------------------------------

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        self._seeds = slot_seeds(seed, self.num_envs, self.n_agents)
        return self._seeds

    def reset(self) -> Array:
        N = self.n_agents
        for c, env in enumerate(self.envs):
            k = c * N
            opts = self._options[k] or None
            obs, infos = env.reset(seed=self._seeds[k], options=opts)
            self._store(c, obs)
            for i, a in enumerate(self.layout.agents):
                self.reset_infos[k + i] = dict(infos[a])
            self._ret[k : k + N] = 0.0
            self._len[c] = 0
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = checked_actions(
            actions, self.num_envs, self.layout.act_dim, "SharedPolicyVecEnv"
        )

    def step_wait(self) -> tuple[Array, Array, Array, list[dict[str, Any]]]:
        if self._actions is None:
            raise ValidationError("SharedPolicyVecEnv: step_wait() called before step_async()")
        N, lay = self.n_agents, self.layout
        rews = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for c, env in enumerate(self.envs):
            k = c * N
            acts = lay.decode(self._actions[k : k + N], self.action_scale)
            obs, rew, terms, truncs, env_infos = env.step(acts)
            self._len[c] += 1
            for i, a in enumerate(lay.agents):
                rews[k + i] = rew[a]
                self._ret[k + i] += rew[a]
                infos[k + i] = dict(env_infos[a])
            if env.agents:
                self._store(c, obs)
                continue
            terminated = any(terms.values())
            truncated = any(truncs.values()) and not terminated
            last = lay.encode(obs)
            elapsed = round(time.perf_counter() - self._t0, 6)
            for i in range(N):
                info = infos[k + i]
                info["terminal_observation"] = last[i]
                info["TimeLimit.truncated"] = truncated
                info["episode"] = {
                    "r": float(self._ret[k + i]),
                    "l": int(self._len[c]),
                    "t": elapsed,
                }
            dones[k : k + N] = True
            obs, reset_infos = env.reset()
            self._store(c, obs)
            for i, a in enumerate(lay.agents):
                self.reset_infos[k + i] = dict(reset_infos[a])
            self._ret[k : k + N] = 0.0
            self._len[c] = 0
        self._actions = None
        if self.reward_scale != 1.0:
            rews *= self.reward_scale
        return self._obs.copy(), rews, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.envs[k // self.n_agents], attr_name) for k in self._idx(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for c in sorted({k // self.n_agents for k in self._idx(indices)}):
            setattr(self.envs[c], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        return [
            getattr(self.envs[k // self.n_agents], method_name)(*method_args, **method_kwargs)
            for k in self._idx(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._idx(indices)]

    # --- helpers --------------------------------------------------------------------------------

    def _idx(self, indices: Any) -> list[int]:
        return list(self._get_indices(indices))

    def _store(self, c: int, obs: Mapping[str, Any]) -> None:
        N = self.n_agents
        self.layout.encode(obs, out=self._obs[c * N : (c + 1) * N])


# --- dict-API policies from trained models ------------------------------------------------------


class ObsNormalizer:
    """Frozen observation statistics of a ``VecNormalize``: ``clip((o - mean) / sqrt(var + eps))``.

    Parameters
    ----------
    mean, var : (obs_dim,) array_like
    clip_obs : float
    epsilon : float
    """

    def __init__(self, mean: Any, var: Any, clip_obs: float = 10.0, epsilon: float = 1e-8) -> None:
        self.mean = np.asarray(mean, dtype=np.float64).copy()
        self.var = np.asarray(var, dtype=np.float64).copy()
        self.clip_obs = float(clip_obs)
        self.epsilon = float(epsilon)

    @classmethod
    def from_vecnormalize(cls, vn: Any) -> ObsNormalizer | None:
        """A frozen copy of ``vn``'s observation statistics (None if it does not normalise them)."""
        if not getattr(vn, "norm_obs", False):
            return None
        return cls(vn.obs_rms.mean, vn.obs_rms.var, vn.clip_obs, vn.epsilon)

    @classmethod
    def load(cls, path: str | Path) -> ObsNormalizer | None:
        """From a ``VecNormalize.save`` pickle, without needing a VecEnv to attach it to."""
        with open(path, "rb") as f:
            vn = pickle.load(f)  # only files the train scripts wrote
        return cls.from_vecnormalize(vn)

    def normalize_obs(self, obs: Array) -> Array:
        o = (np.asarray(obs, dtype=np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(o, -self.clip_obs, self.clip_obs).astype(np.float32)


def _normalizer_obs(normalizer: Any, obs: Array) -> Array:
    if normalizer is None:
        return obs
    return normalizer.normalize_obs(obs)


class SharedPolicy:
    """A model trained on :class:`SharedPolicyVecEnv` as a dict-API policy.

    Parameters
    ----------
    model : stable-baselines3 model
        Anything with ``predict(obs_batch, state, episode_start, deterministic)``.
    env : PositiveConsensusEnv
        An env with the layout the model was trained on.
    action_scale : float
        The scale used in training.
    normalizer : ObsNormalizer, optional
        Observation statistics from training.
    """

    def __init__(
        self,
        model: Any,
        env: PositiveConsensusEnv,
        action_scale: float | None = None,
        normalizer: Any = None,
    ) -> None:
        env = _check_env(env, "SharedPolicy")
        self.model = model
        self.layout = SharedLayout.from_env(env)
        if model.observation_space.shape != (self.layout.obs_dim,):
            raise ValidationError(
                f"SharedPolicy: the model observes {model.observation_space.shape}; the env's "
                f"padded observations have shape ({self.layout.obs_dim},)"
            )
        self.action_scale = check_action_scale(action_scale, env)
        self.normalizer = normalizer

    def predict(
        self,
        observation: Mapping[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, Array], Any]:
        obs = _normalizer_obs(self.normalizer, self.layout.encode(observation))
        act, _ = self.model.predict(obs, deterministic=deterministic)
        return self.layout.decode(act, self.action_scale), None


class SingleAgentPolicy:
    """One learner on its :class:`AgentView`: ``obs_i -> u_i`` in env units."""

    def __init__(self, model: Any, action_scale: float, normalizer: Any = None) -> None:
        self.model = model
        self.action_scale = float(action_scale)
        self.normalizer = normalizer

    def __call__(self, obs: Array, deterministic: bool = True) -> Array:
        o = _normalizer_obs(self.normalizer, np.asarray(obs, dtype=np.float32)[None])
        act, _ = self.model.predict(o, deterministic=deterministic)
        return self.action_scale * np.clip(np.asarray(act, dtype=np.float64)[0], -1.0, 1.0)


class IndependentPolicy:
    """Per-agent learners (``{agent: SingleAgentPolicy}``) as one dict-API policy."""

    def __init__(self, learners: Mapping[str, Callable[..., Array]]) -> None:
        self.learners = dict(learners)

    def predict(
        self,
        observation: Mapping[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, Array], Any]:
        missing = [a for a in observation if a not in self.learners]
        if missing:
            raise ValidationError(f"IndependentPolicy: no learner for agent(s) {missing}")
        return {
            a: self.learners[a](o, deterministic=deterministic) for a, o in observation.items()
        }, None


# --- independent learners -----------------------------------------------------------------


def _zero_input(m: int) -> Callable[..., Array]:
    def act(obs: Array, deterministic: bool = True) -> Array:
        return np.zeros(m)

    return act


class AgentView(gymnasium.Env):
    """One agent's view of the ParallelEnv as a single-agent ``gymnasium.Env``.

    Parameters
    ----------
    env : PositiveConsensusEnv
    agent : str
        The agent this view controls.
    action_scale : float, optional
        Input magnitude that the action 1.0 stands for; default the env's ``action_bound``.
    others : mapping agent -> callable, optional
        How the other agents act: ``others[j](obs_j, deterministic=True) -> u_j`` in env units.
        Agents left out get zero input. Replace them with :meth:`set_others`.

    Observation space: the agent's own (``env.observation_space(agent)``); action space
    ``Box(-1, 1, (m_i,))``; reward: the agent's own. ``terminated``/``truncated`` are the env's.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        env: PositiveConsensusEnv,
        agent: str,
        action_scale: float | None = None,
        others: Mapping[str, Callable[..., Array]] | None = None,
    ) -> None:
        self.env = _check_env(env, "AgentView")
        if agent not in env.possible_agents:
            raise ValidationError(
                f"AgentView: unknown agent {agent!r}; the env has {env.possible_agents}"
            )
        self.agent = agent
        self.action_scale = check_action_scale(action_scale, env)
        self.observation_space = env.observation_space(agent)
        m = int(env.action_space(agent).shape[0])
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (m,), dtype=np.float32)
        self.render_mode = None
        self._others: dict[str, Callable[..., Array]] = {}
        self.set_others(others or {})
        self._obs: dict[str, Array] | None = None

    def set_others(self, others: Mapping[str, Callable[..., Array]]) -> None:
        """Replace the policies of the other agents (missing ones: zero input)."""
        unknown = [a for a in others if a not in self.env.possible_agents]
        if unknown:
            raise ValidationError(f"AgentView.set_others: unknown agent(s) {unknown}")
        self._others = {
            a: others.get(a, _zero_input(int(self.env.action_space(a).shape[0])))
            for a in self.env.possible_agents
            if a != self.agent
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, infos = self.env.reset(seed=seed, options=options)
        return self._obs[self.agent], dict(infos[self.agent])

    def step(self, action: Any) -> tuple[Array, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise ValidationError("AgentView: step() called before reset()")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        actions = {a_: f(self._obs[a_], deterministic=True) for a_, f in self._others.items()}
        actions[self.agent] = self.action_scale * a
        obs, rew, terms, truncs, infos = self.env.step(actions)
        self._obs = obs
        return (
            obs[self.agent],
            float(rew[self.agent]),
            bool(terms[self.agent]),
            bool(truncs[self.agent]),
            dict(infos[self.agent]),
        )

    def close(self) -> None:
        self.env.close()


# --- checkpoints --------------------------------------------------------------------------------

ALGOS = ("ppo", "sac")


def load_checkpoint(
    path: str | Path, env: PositiveConsensusEnv | None = None
) -> SharedPolicy | IndependentPolicy:
    """A dict-API policy from a checkpoint folder written by ``train.ppo`` / ``train.sac``.

    Parameters
    ----------
    path : str or Path
        Folder with ``config.json`` and ``model.zip`` (+ ``vecnormalize.pkl``), or, for
        ``mode="independent"``, one such pair per agent in a sub-folder named after the agent.
    env : PositiveConsensusEnv, optional
        The env to act in (default: one built from the checkpoint's env config). Its layout must
        match the one trained on.
    """
    from stable_baselines3 import PPO, SAC

    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise ValidationError(f"load_checkpoint: {cfg_file} not found (not a checkpoint folder)")
    cfg = json.loads(cfg_file.read_text())
    algo = cfg.get("algo")
    if algo not in ALGOS:
        raise ValidationError(f"load_checkpoint: {cfg_file}: algo {algo!r} not one of {ALGOS}")
    cls = {"ppo": PPO, "sac": SAC}[algo]
    if env is None:
        from . import parallel_env

        env = parallel_env(**cfg["env"])
    scale = float(cfg["action_scale"])

    def part(folder: Path) -> tuple[Any, ObsNormalizer | None]:
        model = cls.load(folder / "model.zip", device="cpu")
        vn = folder / "vecnormalize.pkl"
        return model, (ObsNormalizer.load(vn) if vn.is_file() else None)

    if cfg.get("mode", "shared") == "shared":
        model, norm = part(path)
        return SharedPolicy(model, env, scale, norm)
    learners = {}
    for a in env.possible_agents:
        model, norm = part(path / a)
        learners[a] = SingleAgentPolicy(model, scale, norm)
    return IndependentPolicy(learners)
