"""Many copies of the env stepped together in batched numpy.

:func:`vector_env` builds ``num_envs`` copies of :func:`posc_env.parallel_env` (same keyword
arguments, same dynamics, rewards, observations and random draws) and steps them as one set of
arrays: it is :class:`posc_env.sim.Simulator` with E copies, the simulator of which
``parallel_env`` is the one-copy view. Each copy owns its own ``np.random.Generator``, seeded
and drawn exactly as the ParallelEnv's (initial states, then the switching schedule), so one
copy reproduces a ParallelEnv bitwise and ``k`` copies reproduce ``k`` independent ParallelEnvs
(to round-off: products over many copies may sum in another order).

Arrays (E = ``num_envs``, N agents, ``obs_dim`` = the largest observation, ``act_dim`` = the
largest input size m_i):

=====================  =============================  ================================
quantity               shape                          notes
=====================  =============================  ================================
observations           (E, N, obs_dim) float32        agent i's ParallelEnv observation
                                                      in ``[:, i, :size_i]``, zeros after
                                                      (``observation_mask``)
actions                (E, N, act_dim)                agent i reads ``[:, i, :m_i]``
                                                      (``action_mask``); the rest is ignored
rewards                (E, N) float64
terminations,          (E, N) bool                    all agents of a copy at once
truncations
infos["x"]             (E, sum n_i)                   stacked true states (only with
                                                      ``infos="full"``)
infos["y"], ["e"]      (E, N, l)
infos["y0"]            (E, l)
infos["d"]             (E, q)
infos["t"]             (E,)
infos["graph"]         (E,) int                       active graph of each copy
infos["positivity_     (E, N)
violation"]
infos["action_         (E, N) bool
clipped"]
=====================  =============================  ================================

Copies run on the last axis internally (a state is a ``(sum n_i, E)`` array and a step is a few
matrix products for all copies at once), so the returned arrays are views whose copies axis is
the fastest in memory; they are never modified after they are returned (arrays of past steps
are reused only once nothing refers to them, see :mod:`posc_env.sim.buffers`). Use
``np.ascontiguousarray`` where C order matters. While all copies share the pattern and the
time, ``infos["y0"]`` and ``infos["d"]`` are read-only broadcast views of one row (copy them to
write into them).

Automatic reset (gymnasium's "same-step" mode): when a copy's episode ends (truncation after
``max_cycles`` steps, or termination with ``positivity="terminate"``), ``step`` returns that
step's rewards, terminations and truncations, but the copy is already reset: its entries of
the returned observations and infos are the new episode's first ones. The finished episode's
last observation and infos are in ``infos["final_obs"]`` (E, N, obs_dim) and
``infos["final_info"]`` (a dict of the batched arrays above), with the boolean masks
``infos["_final_obs"]`` / ``infos["_final_info"]`` (E,) of the copies they apply to; both keys
appear only on steps where some copy finished. The new episode continues the copy's own random
stream, as ``parallel_env.reset()`` without a seed does.

Beside it: :class:`~posc_env.policies.batched_reference.BatchedReferencePolicy` (the paper's
controller on
these arrays) and :class:`~posc_env.rl.sb3.SharedPolicyVecEnv`, a stable-baselines3 ``VecEnv`` over
all ``E * N`` agents for parameter-shared training (the observation convention of
:mod:`posc_env.rl.sb3`).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from posc_env.envs.parallel import PositiveConsensusEnv
from posc_env.errors import ValidationError
from posc_env.sim import Simulator, make_config
from posc_env.sim.backend import make_backend
from posc_env.validation import Array, check_integer

__all__ = ["VectorPositiveConsensusEnv", "vector_env"]


def vector_env(
    num_envs: int, *, backend: str = "numpy", device: Any = None, **kwargs: Any
) -> VectorPositiveConsensusEnv:
    """``num_envs`` copies of ``posc_env.parallel_env(**kwargs)``, stepped together.

    See :class:`VectorPositiveConsensusEnv` and the module docstring; ``backend="torch"``
    (with ``device="cpu"``, ``"cuda"`` or a ``torch.device``) steps them as torch tensors.
    """
    return VectorPositiveConsensusEnv(num_envs, backend=backend, device=device, **kwargs)


class VectorPositiveConsensusEnv(Simulator):
    """``num_envs`` copies of :class:`~posc_env.envs.parallel.PositiveConsensusEnv` as batched
    arrays.

    Parameters
    ----------
    num_envs : int
        Number of copies E. The memory they need is estimated before anything is allocated
        (:mod:`posc_env.sim.memory`, a few kB a copy of the paper scenario); a batch beyond
        half of the machine's memory (half of the device's with torch on CUDA) is refused
        with the estimate in the message.
    backend : {"numpy", "torch"}
        The array library of the step (:mod:`posc_env.sim.backend`). With ``"torch"`` the
        observations, rewards, terminations, truncations and infos are tensors on ``device``
        and actions may be tensors; the semantics are the numpy backend's (equal to float64
        round-off). The sparse large-N path is numpy only.
    device : None, str or torch.device
        numpy: None or ``"cpu"``; torch: a device torch can compute on here (default
        ``"cpu"``), tried at construction (:func:`posc_env.sim.backend.make_backend`):
        ``"meta"``, a backend torch was not built with (``"xpu"``) or a device index beyond
        those present is refused there, not at the first reset.
    **kwargs
        Every keyword of :func:`posc_env.parallel_env` except ``render_mode`` (render one copy
        with a ParallelEnv instead).

    Attributes
    ----------
    env : PositiveConsensusEnv
        A one-copy ParallelEnv of the same config (built on first use): the per-agent spaces.
    observation_mask : (N, obs_dim) bool ndarray
        True at the real entries of each agent's padded observation.
    action_mask : (N, act_dim) bool ndarray
        True at the entries each agent reads.
    single_observation_space, single_action_space : Box
        One copy's arrays: (N, obs_dim) and (N, act_dim).
    observation_space, action_space : Box
        All copies: (E, N, obs_dim) and (E, N, act_dim).
    """

    metadata = {"name": "posc_v0", "autoreset_mode": "same-step"}
    render_mode = None

    def __init__(
        self, num_envs: int, *, backend: str = "numpy", device: Any = None, **kwargs: Any
    ) -> None:
        E = check_integer(num_envs, "num_envs", minimum=1)
        be = make_backend(backend, device)
        if kwargs.get("render_mode") is not None:
            raise ValidationError(
                "vector_env does not render; render one copy with posc_env.parallel_env"
            )
        kwargs.pop("render_mode", None)
        config = make_config(**kwargs)
        super().__init__(config, E, padded=True, backend=be)
        self._env: PositiveConsensusEnv | None = None
        self.possible_agents = list(self.layout.names)
        b = config.action_bound
        N, D, dtype = self.N, self.obs_dim, self.layout.dtype
        self.single_observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (N, D), dtype=dtype)
        self.single_action_space = gymnasium.spaces.Box(-b, b, (N, self.act_dim), np.float32)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (E, N, D), dtype=dtype)
        self.action_space = gymnasium.spaces.Box(-b, b, (E, N, self.act_dim), np.float32)
        self._false_en = np.zeros((E, N), dtype=bool)  # shared by the steps where none ends
        self._false_en.setflags(write=False)
        if not be.is_numpy:
            self._false_en = be.zeros((E, N), bool)

    @property
    def env(self) -> PositiveConsensusEnv:
        """A one-copy ParallelEnv of the same config (its per-agent spaces and layout)."""
        if self._env is None:
            self._env = PositiveConsensusEnv.from_config(self.config)
        return self._env

    def observation_layout(self, agent: str) -> dict[str, slice]:
        """Where each part sits in ``agent``'s observation (as the ParallelEnv's)."""
        if agent not in self.layout.index:
            raise ValidationError(f"observation_layout: unknown agent {agent!r}")
        return self.layout.slices(self.layout.index[agent])

    def reset(
        self, seed: Any = None, options: Any = None, per_copy: bool = True
    ) -> tuple[Array, dict[str, Any]]:
        """Start a new episode in every copy.

        Parameters
        ----------
        seed : None, int or sequence of E ints/None
            An int seeds copy k with ``seed + k``; a list gives each copy its seed; None keeps
            each copy's generator (a fresh one the first time), as ``parallel_env.reset()``.
        options : mapping, sequence of E mappings/None, or None
            ``parallel_env.reset`` options (``"x0"``, ``"w0"``), for all copies or per copy.

        Returns
        -------
        observations : (E, N, obs_dim) ndarray
        infos : dict of batched arrays (see the module docstring)
        """
        super().reset(seed, options, per_copy)
        return self.observations, self.infos()

    def step(self, actions: Any) -> tuple[Array, Array, Array, Array, dict[str, Any]]:
        """Advance every copy by ``dt``; finished copies are reset in the same step.

        Parameters
        ----------
        actions : (E, N, act_dim) array_like
            Agent i of copy k applies ``actions[k, i, :m_i]``; padding is ignored. Real
            floats or integers only (a numpy array, nested lists, or a dense torch tensor,
            detached if it requires grad): bool, complex, strings, date/time, object arrays
            and sparse tensors raise InputTypeError. Finite values outside
            ``[-action_bound, action_bound]`` are clipped (and flagged in
            ``infos["action_clipped"]``); NaN or infinite values raise ValidationError.

        Returns
        -------
        observations : (E, N, obs_dim)
        rewards : (E, N) float64
        terminations, truncations : (E, N) bool
        infos : dict (see the module docstring)
        """
        if not self.ready:
            raise ValidationError("step() called before reset()")
        self.put_actions(actions)
        dead, trunc = self.advance()
        obs, rewards = self.observations, self.rewards
        done = dead if trunc is dead else dead | trunc
        if done is self._no_dead or not done.any():
            terms = truncs = self._false_en
            return obs, rewards, terms, truncs, self.infos()
        N = self.N
        to = self.backend.asarray  # (numpy: the arrays themselves)
        terms = to(np.repeat(dead[:, None], N, axis=1))
        truncs = to(np.repeat(trunc[:, None], N, axis=1))
        final_infos = self.infos()
        self.restart(np.flatnonzero(done))
        infos = self.infos()
        infos["final_obs"] = obs
        infos["_final_obs"] = infos["_final_info"] = to(done)
        infos["final_info"] = final_infos
        return self.observations, rewards, terms, truncs, infos

    @property
    def unwrapped(self) -> VectorPositiveConsensusEnv:
        """This env (wrappers such as the positivity shield forward it)."""
        return self

    def close(self) -> None:
        """Nothing to release (kept for the Gymnasium API)."""
