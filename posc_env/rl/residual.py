"""Residual RL on the certified controller: a learned correction added to the reference input.

With state observations the applied input of agent i is the shield's projection of

    u_i = u_ref,i(obs) + residual_scale * a_i,

where ``u_ref`` is :class:`~posc_env.policies.reference.ReferencePolicy` with state feedback and
the sampled design ``design(scenario, "state", dt=env.dt)`` (positive by certificate at the
env's dt; :mod:`posc_env.control.sampled`), ``a_i`` the learner's action in [-1, 1] and the
projection :class:`~posc_env.safety.PositivityShield` (the closest input in the box that keeps
the next sampled state nonnegative for every nonnegative disturbance), applied by the policy
itself at the observed states (:meth:`ResidualController.observed_state`) with the model's
matrices, so the same policy runs on any env of its layout. A learner that outputs 0 is the
reference controller.

With output observations (``observation="output"``: the agents see y_i, not x_i) the shield has
no state to project at, and the learner must not see one. The reference is then the output
feedback design ``design(scenario, "output", dt=env.dt)`` and the correction only adds input:

    u_i = u_ref,i(obs) + min(residual_scale * max(a_i, 0), room_i),

``room_i = max(0, bound - u_ref,i)`` the headroom to the input box. The certificate keeps the
next state of the reference loop nonnegative from every nonnegative state, and the correction
adds ``Gamma_i delta_i >= 0`` to it (``Gamma_i = int_0^dt e^{A_i s} ds B_i >= 0`` for a positive
system), so the sum stays nonnegative without reading the state: the price is a one-sided
correction (the learner can raise the reference's input, never lower it).

- :class:`ResidualController` -- ``(observations, corrections) -> shielded inputs``;
- :class:`ResidualEnv` -- the ParallelEnv wrapper the learner trains on (its actions are the
  corrections; ``python -m train.ppo --residual``);
- :class:`ResidualPolicy` and :func:`load_residual` -- a trained correction as a dict-API policy
  (reference + correction + shield), from a checkpoint folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from posc_env.errors import ValidationError
from posc_env.policies.reference import episode_starts
from posc_env.rl.actions import check_parallel_env
from posc_env.safety import PositivityShield
from posc_env.validation import Array

__all__ = ["ResidualController", "ResidualEnv", "ResidualPolicy", "load_residual"]

#: The relative rounding error of a float32 observation is at most 2^-24; twice that, to spare.
FLOAT32_ROUNDING = 2.0**-23


def feedback_of(env: Any) -> str:
    """The reference's feedback for ``env``: ``"state"`` when it observes states, else
    ``"output"`` (the residual then only adds input; module docstring)."""
    return "state" if env.unwrapped.observation == "state" else "output"


def reference_design(env: Any) -> Any:
    """``design(env.scenario, feedback, dt=env.dt)``: the certified sampled design, with the
    feedback the env's observations allow (:func:`feedback_of`)."""
    from posc_env.control import design

    base = env.unwrapped
    return design(base.scenario, feedback=feedback_of(base), dt=base.dt)


class ResidualController:
    """Reference input plus correction, behind the positivity shield, for one env layout.

    The shield projects with the states the agents observe (``observation="state"``: x_i is
    part of each observation) and the matrices of ``env``'s model: built on the nominal env, a
    policy keeps its nominal model on perturbed plants, as the reference's design does. With
    output observations the correction is one-sided instead (module docstring).

    Parameters
    ----------
    env : ParallelEnv of posc_env
        The model (bare or wrapped); ``reference="generator"``.
    design : Design, optional
        The reference gains (default :func:`reference_design`, computed here).
    """

    def __init__(self, env: Any, design: Any = None) -> None:
        from posc_env.policies.reference import ReferencePolicy

        self.env = check_parallel_env(env, "ResidualController")
        base = env.unwrapped
        self.feedback = feedback_of(base)
        self.reference = ReferencePolicy(
            base,
            gains=design if design is not None else reference_design(base),
            feedback=self.feedback,
        )
        #: The projection, with state feedback only (output feedback has no state to project
        #: at: its correction is one-sided instead).
        self.shield = (
            PositivityShield(base.engine, base.dt, base.action_bound)
            if self.feedback == "state"
            else None
        )
        self._bound = float(base.action_bound)
        self._scale = float(base.action_scale)  # the env's u = scale * a (1: v0's inputs)
        self._start = base.engine.u_start
        self.agents = list(base.possible_agents)
        if self.feedback == "state":
            self._x = {a: base.observation_layout(a)["x"] for a in self.agents}

    def reset(self) -> None:
        self.reference.reset()

    def observed_state(self, observations: dict[str, Any]) -> Array:
        """The stacked states x_i of the (float32) observations, each lowered by its largest
        rounding error: below the true state, so a projection that keeps ``Phi x + Gamma u``
        nonnegative at it keeps it at the true state (``Phi >= 0``: a positive system)."""
        x = np.concatenate([np.asarray(observations[a], float)[self._x[a]] for a in self.agents])
        return x - FLOAT32_ROUNDING * np.abs(x)

    def __call__(self, observations: dict[str, Any], corrections: dict[str, Any]) -> dict:
        """The shielded actions ``proj(a_ref(observations) + corrections)``, by agent, in the
        env's action units (the projection itself acts on the inputs ``u = scale * a``)."""
        return self.act(observations, corrections)[1]

    def act(
        self, observations: dict[str, Any], corrections: dict[str, Any]
    ) -> tuple[dict[str, Array], dict[str, Array]]:
        """The reference's actions and the applied ones, by agent, for one step: the reference
        is called once (with output feedback it advances its observer, fed the reference's own
        input, so that observer and plant stay in the certified positive loop)."""
        a_ref = self.reference(observations)
        if self.feedback == "output":  # one-sided: only ever adds input, within the box
            out = {}
            for k in self.agents:
                ref = np.asarray(a_ref[k], float)
                room = np.maximum(0.0, self._bound / self._scale - ref)
                up = np.minimum(np.maximum(np.asarray(corrections[k], float), 0.0), room)
                out[k] = ref + up
            return a_ref, out
        a = np.concatenate(
            [np.asarray(a_ref[k], float) + np.asarray(corrections[k], float) for k in self.agents]
        )
        x = self.observed_state(observations)
        u = self._scale * a.reshape(-1, 1)
        assert self.shield is not None  # state feedback
        safe = self.shield.project(x.reshape(-1, 1), u).u[:, 0] / self._scale
        s = self._start
        return a_ref, {a: safe[s[i] : s[i + 1]] for i, a in enumerate(self.agents)}


class ResidualEnv(BaseParallelWrapper):
    """A ParallelEnv whose actions are corrections to the reference input (module docstring).

    Parameters
    ----------
    env : ParallelEnv of posc_env
    design : Design, optional
        Reference gains (default: designed here; pass one to share it across env copies).

    Notes
    -----
    The action space is the env's; the learner's scaling (``SharedPolicyVecEnv``'s
    ``action_scale``) is the residual scale. ``infos[a]["reference_action"]`` is the reference
    part and ``infos[a]["applied_action"]`` the shielded sum of the step.
    """

    def __init__(self, env: Any, design: Any = None) -> None:
        super().__init__(check_parallel_env(env, "ResidualEnv"))
        self.controller = ResidualController(env, design)
        self._obs: dict[str, Array] | None = None

    @property
    def agents(self) -> list[str]:  # type: ignore[override]
        return self.env.agents

    @property
    def possible_agents(self) -> list[str]:  # type: ignore[override]
        return self.env.possible_agents

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, infos = self.env.reset(seed=seed, options=options)
        self.controller.reset()
        self._obs = obs
        return obs, infos

    def step(self, actions: dict[str, Any]) -> Any:
        if self._obs is None or not self.env.agents:
            return self.env.step(actions)  # the env's own "reset first" / "finished" error
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValidationError(f"ResidualEnv: no action for agent(s) {missing}")
        ref, applied = self.controller.act(self._obs, actions)
        obs, rewards, terms, truncs, infos = self.env.step(applied)
        for a in infos:
            infos[a].update(reference_action=ref[a], applied_action=applied[a])
        self._obs = obs
        return obs, rewards, terms, truncs, infos


class ResidualPolicy:
    """A trained correction on top of the reference, behind the shield, as a dict-API policy.

    Parameters
    ----------
    residual : policy
        The correction's dict-API policy (a :class:`~posc_env.rl.sb3.SharedPolicy` whose action
        scale is the residual scale).
    controller : ResidualController
        Built on the env (model) the policy acts in.
    """

    def __init__(self, residual: Any, controller: ResidualController) -> None:
        self.residual = residual
        self.controller = controller

    def reset(self) -> None:
        self.controller.reset()

    def predict(
        self,
        observation: dict[str, Any],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, Array], Any]:
        if episode_starts(episode_start):  # the output reference's observer starts afresh
            self.controller.reset()
        corr, _ = self.residual.predict(observation, deterministic=deterministic)
        return self.controller(observation, corr), None


def load_residual(path: str | Path, env: Any = None) -> ResidualPolicy:
    """The policy of a ``python -m train.ppo --residual`` checkpoint: the reference (its
    certified sampled design, rebuilt on ``env``), plus the loaded correction, behind the shield.

    Parameters
    ----------
    path : str or Path
        The checkpoint folder.
    env : ParallelEnv of posc_env, optional
        The env (model) the policy acts in: the reference is designed on it and the shield
        uses its matrices (default: one built from the checkpoint's env config, whose scenario
        must be the recorded one, as for :func:`~posc_env.rl.sb3.load_checkpoint`).

    Raises
    ------
    ValidationError
        Naming ``config.json``: the checkpoint was not trained with ``--residual``, its env
        config holds an unknown key or a value ``parallel_env`` refuses, or the reference
        cannot be designed on the env; and for every defect
        :func:`~posc_env.rl.sb3.load_checkpoint` finds (the model is read the same way:
        nothing in the folder is unpickled, imported or evaluated).
    """
    from posc_env.errors import DesignError
    from posc_env.rl.checkpoint import env_from_config, read_config
    from posc_env.rl.sb3 import load_policy

    path = Path(path)
    cfg, cfg_file = read_config(path)
    if not cfg.get("args", {}).get("residual", False):
        raise ValidationError(
            f"{cfg_file}: not a residual checkpoint (args.residual is not true); load it with "
            "posc_env.rl.sb3.load_checkpoint"
        )
    if env is None:
        env = env_from_config(cfg, cfg_file)
    policy = load_policy(path, cfg, cfg_file, env)
    try:
        controller = ResidualController(env)
    except (ValidationError, DesignError) as exc:
        raise ValidationError(f"{cfg_file}: the reference controller: {exc}") from None
    return ResidualPolicy(policy, controller)
