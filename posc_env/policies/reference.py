"""The paper's distributed controller as a policy of
:class:`~posc_env.envs.parallel.PositiveConsensusEnv`.

State feedback (eq. ``con-obs-1``)::

    u_i = K_1i x_i + K_2i w_i

Output feedback (eq. ``con-obs-2``)::

    u_i = K_1i xi_i + K_2i w_i,   xi_i' = (A_i - K_3i C_i) xi_i + B_i u_i + K_3i y_i,  xi_i(0) = 0

``w_i`` is the reference generator's state, which the env runs and puts in every observation
(``reference="generator"``). The observer runs inside the policy, discretised exactly at the
env's ``dt`` with ``u_i`` and ``y_i`` held over the step (zero-order hold)::

    xi_i[k+1] = e^{F_i dt} xi_i[k] + G_i [u_i[k]; y_i[k]],   F_i = A_i - K_3i C_i,
    G_i = ∫_0^dt e^{F_i s} ds [B_i, K_3i].

Measurements are read low. An observation in a dtype narrower than the env's float64 state
(float32 by default) is the true value rounded to nearest; the policy uses the low end of that
rounding interval (:func:`read_low`), so every measured ``x_i`` or ``y_i`` it acts on is at most
the truth. With ``-K1 >= 0`` and an observer gain ``Gy >= 0`` this keeps every certified loop
positive: a measurement read low can only raise the next ``x`` (through ``-Bd K1``) and the
observer error ``xbar = x - xi`` (through ``Gy``), never lower them. Rounding to nearest would
instead let a zero-slack entry of the one-step matrix push a state below zero (about -1e-7 of
the start's scale). float64 observations are the state itself and are used as they are.

All agents are stacked: one block-diagonal product per step, whatever the number of agents.
Agent i's action uses only agent i's observation (its own ``x_i`` or ``y_i`` and ``w_i``): the
controller is distributed, and all communication happens in the generator.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from posc_env.control.gains import Design
from posc_env.errors import ValidationError
from posc_env.sim.engine import block_diag
from posc_env.validation import Array, check_choice

FEEDBACKS = ("output", "state")
GAIN_SOURCES = ("designed", "published")


def resolve_design(scenario: Any, gains: Any, feedback: str | None) -> Design:
    """The :class:`Design` that ``gains`` names, checked against ``scenario``.

    Parameters
    ----------
    scenario : Scenario
    gains : {"designed", "published"} or Design
        ``"designed"`` calls :func:`posc_env.control.design`, ``"published"``
        :func:`posc_env.control.published_design` (the published gains, verified).
    feedback : {"output", "state"} or None
        None: ``"output"`` for a named source, the design's own for a Design.
    """
    if isinstance(gains, Design):
        design = gains
        fb = design.feedback if feedback is None else check_choice(feedback, "feedback", FEEDBACKS)
    elif isinstance(gains, str):
        check_choice(gains, "gains", GAIN_SOURCES)
        fb = "output" if feedback is None else check_choice(feedback, "feedback", FEEDBACKS)
        from posc_env.control import design as _design
        from posc_env.control import published_design as _published_design

        design = (
            _design(scenario, feedback=fb)
            if gains == "designed"
            else _published_design(scenario, feedback=fb)
        )
    else:
        raise ValidationError(
            f"gains must be 'designed', 'published' or a Design; found {type(gains).__name__}"
        )
    check_design(scenario, design, fb)
    return design


def check_design(scenario: Any, design: Design, feedback: str) -> None:
    """Agent names and gain shapes of ``design`` match ``scenario``; output feedback has K3."""
    names = scenario.agent_names
    if list(design.agents) != names:
        raise ValidationError(
            f"design: agents {list(design.agents)} do not match the scenario's {names}"
        )
    n0 = scenario.pattern.n0
    for a in scenario.agents:
        g = design.agents[a.name]
        shapes = [("K1", g.K1, (a.m, a.n)), ("K2", g.K2, (a.m, n0))]
        if feedback == "output":
            if g.K3 is None:
                raise ValidationError(
                    f"{a.name}: output feedback needs an observer gain K3; the design has none "
                    f"(it was made for {design.feedback} feedback)"
                )
            shapes.append(("K3", g.K3, (a.n, a.l)))
        for label, mat, shape in shapes:
            found = np.shape(mat)
            if found != shape:
                raise ValidationError(f"{a.name}: {label} has shape {found}; expected {shape}")


UNCERTIFIED = ("warn", "raise", "ignore")


def check_sampling_period(
    scenario: Any, design: Design, feedback: str, dt: float, uncertified: str = "warn"
) -> list[str]:
    """Check that the held loop at period ``dt`` is positive by the exact sampled certificate.

    For every agent type, the one-step matrix of the sampled loop
    (:func:`posc_env.control.sampled.step_matrix`, with the observer this policy runs) must be
    entrywise nonnegative at ``dt``; the message quotes the certified set of periods from
    ``design.info["sampled"]`` (:class:`~posc_env.control.sampled.SampledCertificate`). A
    sampled design (``design(..., dt=h)``) holds for ``h`` only: another ``dt`` is an error
    whatever ``uncertified`` says.

    Parameters
    ----------
    scenario : Scenario
    design : Design
    feedback : {"output", "state"}
    dt : float
    uncertified : {"warn", "raise", "ignore"}
        What to do when ``dt`` is not certified: warn (``gymnasium.logger.warn``), raise
        :class:`~posc_env.errors.ValidationError`, or nothing.

    Returns
    -------
    list of str
        One message per uncertified agent type (empty when ``dt`` is certified).
    """
    import gymnasium

    from posc_env.control.sampled_verification import (
        most_negative_entry,
        sampled_certificate,
        step_matrix,
    )
    from posc_env.control.sampled_verification import negative_entries as _negative

    action = check_choice(uncertified, "uncertified", UNCERTIFIED)
    h = float(dt)
    sampled = design.info.get("discretisation") == "sampled"
    if sampled and abs(h - float(design.info["dt"])) > 1e-9 * h:
        raise ValidationError(
            f"design: these are sampled gains for dt = {float(design.info['dt']):g}; the env's "
            f"dt = {h:g} (design again with design(..., dt={h:g}))"
        )
    observer = "discrete" if sampled else "zoh"
    certs = design.info.get("sampled", {}).get(feedback, {})
    out = []
    for group in scenario.agent_types():
        a = scenario.agents[group[0]]
        g = design.agents[a.name]
        K3 = g.K3 if feedback == "output" else None
        T = step_matrix(a, g.K1, g.K2, K3, h, observer)
        if not _negative(T).any():
            reason = _low_reads_uncovered(a, g, K3, h, observer)
            if reason:
                names = ", ".join(scenario.agent_names[i] for i in group)
                out.append(
                    f"{names}: the sampled {feedback}-feedback loop at dt = {h:g} is positive "
                    f"for exact measurements, but {reason}: rounded observations (float32) are "
                    "not covered by its certificate"
                )
            continue
        low, where = most_negative_entry(T, a.n, g.K2.shape[1], K3 is not None)
        cert = certs.get(a.name)
        if cert is None:
            cert = sampled_certificate(a, g.K1, g.K2, K3, h_max=max(2.0 * h, 2.0))
        names = ", ".join(scenario.agent_names[i] for i in group)
        out.append(
            f"{names}: the sampled {feedback}-feedback loop is not positive by certificate at "
            f"dt = {h:g}: its one-step matrix has {where} = {low:.3g} < 0 (the periods where it is "
            f"positive, exactly: {cert.describe()}); nonnegative starts may leave the positive "
            "orthant. A "
            f"sampled design, design(..., dt={h:g}), is positive by certificate at this dt"
        )
    if out and action == "raise":
        raise ValidationError("; ".join(out))
    if action == "warn":
        for msg in out:
            gymnasium.logger.warn(msg)
    return out


def check_input_range(
    scenario: Any, design: Design, feedback: str, bound: float, uncertified: str = "warn"
) -> list[str]:
    """Check that a state-feedback design's first inputs fit the env's range.

    The certificate covers the linear loop; an input clipped at the env's largest input
    ``bound`` (``env.action_bound``: ``action_scale`` in interface v1) leaves it. The largest
    first input over every start in ``x0_range`` is exact
    (:func:`posc_env.control.scale.first_input_bound`); output feedback starts its observer at
    0 and is not checked. ``uncertified`` as in :func:`check_sampling_period`.

    Returns
    -------
    list of str
        One message when the inputs may be clipped, else empty.
    """
    import gymnasium

    from posc_env.control.scale import first_input_bound

    if feedback != "state":
        return []
    peak = first_input_bound(scenario, design)
    if peak <= bound:
        return []
    msg = (
        f"the design's first inputs reach {peak:.4g} over the starts in x0_range, beyond the "
        f"env's largest input {bound:g} (action_bound; action_scale in interface v1): clipped "
        "inputs are not covered by the certificate; build the env with "
        f"action_scale >= {peak:.4g}"
    )
    if uncertified == "raise":
        raise ValidationError(msg)
    if uncertified == "warn":
        gymnasium.logger.warn(msg)
    return [msg]


def _low_reads_uncovered(agent: Any, g: Any, K3: Any, h: float, observer: str) -> str:
    """Why measurements read low might not keep the loop positive ("" when they do): the
    argument of the module docstring needs ``K1 <= 0`` and the observer's ``Gy >= 0``."""
    from posc_env.control.sampled_verification import observer_step

    K1 = np.asarray(g.K1, dtype=float)
    if K1.max(initial=0.0) > 0:
        return f"K1 has a positive entry ({K1.max():.3g})"
    if K3 is not None:
        Gy = observer_step(agent, K3, h, observer)[2]
        if Gy.min(initial=0.0) < 0:
            return f"its observer's y-gain has a negative entry ({Gy.min():.3g})"
    return ""


def read_low(values: Array, dtype: Any) -> Array:
    """Each entry of ``values`` (observations of dtype ``dtype``, as float64) lowered to the low
    end of its rounding interval: ``v - |v| eps - tiny`` with ``eps`` the dtype's machine
    epsilon (twice the round-to-nearest bound, so the float64 product's own rounding cannot
    lift the result above the truth) and ``tiny`` its smallest subnormal. float64 (or wider)
    observations are returned unchanged: they are the env's state exactly.

    Parameters
    ----------
    values : ndarray
        Measurements as float64.
    dtype : numpy dtype
        The dtype the env delivered them in.
    """
    dt = np.dtype(dtype)
    if dt.kind != "f" or dt.itemsize >= 8:
        return values
    fi = np.finfo(dt)
    return values - (np.abs(values) * float(fi.eps) + float(fi.smallest_subnormal))


def observer_for(design: Design, agent: Any, K3: Any, dt: float) -> tuple[Array, Array]:
    """``(Phi, [Gu, Gy])`` of the observer a policy runs for ``design`` at period ``dt``.

    Continuous-time gains: :func:`observer_matrices` (exact ZOH of the paper's observer); a
    sampled design: the discrete observer ``(Ad - K3 C, [Bd, K3])`` it was designed with.
    """
    from posc_env.control.sampled_verification import observer_step

    if design.info.get("discretisation") == "sampled":
        Phi, Gu, Gy = observer_step(agent, K3, dt, "discrete")
        return Phi, np.hstack([Gu, Gy])
    return observer_matrices(agent.A, agent.B, agent.C, np.asarray(K3, dtype=float), dt)


def observer_matrices(A: Array, B: Array, C: Array, K3: Array, h: float) -> tuple[Array, Array]:
    """Exact ZOH discretisation of ``xi' = (A - K3 C) xi + [B, K3] [u; y]`` for step ``h``.

    Returns
    -------
    Phi : (n, n) ndarray
        ``e^{(A - K3 C) h}``.
    Gamma : (n, m + l) ndarray
        ``∫_0^h e^{(A - K3 C) s} ds [B, K3]``.
    """
    from posc_env.control.sampled_verification import zoh_observer

    return zoh_observer(A, B, C, K3, h)


class ReferencePolicy:
    """The certified distributed controller, acting on an env's observations.

    Parameters
    ----------
    env : PositiveConsensusEnv
        Built with ``reference="generator"``; for ``feedback="state"`` also with
        ``observation="state"``. Output feedback works with either observation mode (in state
        mode it forms ``y_i = C_i x_i`` itself).
    gains : {"designed", "published"} or Design
        Where the gains come from (see :func:`resolve_design`).
    feedback : {"output", "state"}, optional
        Controller ``con-obs-2`` or ``con-obs-1``. Default: ``"output"`` (the paper's choice), or
        the Design's own feedback when a Design is given.
    model : Scenario, optional
        The plant model the controller believes in: ``gains="designed"`` designs on it and the
        observer runs its ``A_i, B_i, C_i``. Default: the env's own scenario. Pass the nominal
        scenario to run a nominal design on an env of perturbed plants
        (:func:`posc_env.scenarios.perturb`); its agents must have the env's names and sizes.
    uncertified : {"warn", "raise", "ignore"}
        What to do when the env's ``dt`` is outside the exact sampled-data positivity
        certificate of the gains (:func:`check_sampling_period`). ``gains="designed"`` designs
        continuous-time gains; a Design from ``design(scenario, dt=env.dt)`` is certified at
        the env's dt (and refused at any other).

    Notes
    -----
    ``predict`` follows stable-baselines3 lifted to the dict API; ``state`` is the stacked
    observer state (``None`` for state feedback, which has none). Inputs are clipped to the
    env's ``action_bound`` before they enter the observer, so the observer sees the input the
    plant gets. ``__call__(observations)`` keeps its own observer state; call :meth:`reset` at
    the start of every episode.
    """

    def __init__(
        self,
        env: Any,
        gains: Any = "designed",
        feedback: str | None = None,
        model: Any = None,
        uncertified: str = "warn",
    ) -> None:
        check_choice(uncertified, "uncertified", UNCERTIFIED)
        reference = getattr(env, "reference", None)
        if reference != "generator":
            raise ValidationError(
                "ReferencePolicy needs the generator state w_i in the observations; build the "
                f"env with reference='generator' (found reference={reference!r})"
            )
        fb = None if feedback is None else check_choice(feedback, "feedback", FEEDBACKS)
        _check_observation(env, fb)  # before a possibly slow design
        scenario = env.scenario if model is None else check_model(env.scenario, model)
        self.design = resolve_design(scenario, gains, fb)
        self.feedback = fb if fb is not None else self.design.feedback
        _check_observation(env, self.feedback)
        self.env = env
        self.agents = list(env.possible_agents)  # the env's names, in the scenario's order
        self.dt = float(env.dt)
        self.uncertified = check_sampling_period(
            scenario, self.design, self.feedback, self.dt, uncertified
        )
        self.action_bound = float(env.action_bound)
        self.uncertified += check_input_range(
            scenario, self.design, self.feedback, self.action_bound, uncertified
        )
        #: Inputs per unit of action (``u = action_scale * a``; 1 when actions are inputs).
        self.action_scale = float(getattr(env, "action_scale", 1.0))
        eng = env.engine
        self._u_start = eng.u_start.copy()
        self._n_xi = int(eng.n.sum())
        sparse = bool(eng.sparse)
        gains_ = [self.design.agents[a.name] for a in scenario.agents]

        # Where x_i / y_i and w_i sit in the concatenation of all observations.
        own_key = "x" if env.observation == "state" else "y"
        own, w, off = [], [], 0
        for a in self.agents:
            lay = env.observation_layout(a)
            own.append(np.arange(lay[own_key].start, lay[own_key].stop) + off)
            w.append(np.arange(lay["w"].start, lay["w"].stop) + off)
            off += int(env.observation_space(a).shape[0])
        self._obs_size = off
        self._idx_own = np.concatenate(own)
        self._idx_w = np.concatenate(w)

        self._K1 = block_diag([np.asarray(g.K1, dtype=float) for g in gains_], sparse)
        self._K2 = block_diag([np.asarray(g.K2, dtype=float) for g in gains_], sparse)
        if self.feedback == "output":
            self._C = (
                block_diag([a.C for a in scenario.agents], sparse)
                if env.observation == "state"
                else None
            )
            phis, gbs, gys = [], [], []
            for a, g in zip(scenario.agents, gains_, strict=True):
                Phi, Gam = observer_for(self.design, a, g.K3, self.dt)
                phis.append(Phi)
                gbs.append(Gam[:, : a.m])
                gys.append(Gam[:, a.m :])
            self._Phi = block_diag(phis, sparse)
            self._Gu = block_diag(gbs, sparse)
            self._Gy = block_diag(gys, sparse)
        self._state: Array | None = None

    # --- the calling convention ----------------------------------------------------------------

    def initial_state(self) -> Array | None:
        """Observer state at an episode start: ``xi_i(0) = 0`` (None for state feedback)."""
        return np.zeros(self._n_xi) if self.feedback == "output" else None

    def reset(self) -> None:
        """Reset the observer state used by :meth:`__call__`."""
        self._state = self.initial_state()

    def predict(
        self,
        observation: dict[str, Any],
        state: Array | None = None,
        episode_start: Any = None,
        deterministic: bool = False,
    ) -> tuple[dict[str, Array], Array | None]:
        """Actions for all agents, and the observer state after this step.

        Parameters
        ----------
        observation : dict of str to ndarray
            One observation per agent (all agents of the env).
        state : (sum n_i,) ndarray or None
            Stacked observer states ``xi`` at this observation; None starts an episode.
        episode_start : bool, array_like of bool or dict, optional
            Any true entry resets the observers to ``xi(0) = 0``.
        deterministic : bool
            Ignored: the controller is deterministic.

        Returns
        -------
        actions : dict of str to (m_i,) ndarray
        state : (sum n_i,) ndarray or None
            ``xi`` at the next sample (None for state feedback).
        """
        flat, src = self._gather(observation)
        w = flat[self._idx_w]
        own = read_low(flat[self._idx_own], src)
        if self.feedback == "state":
            u = self._K1 @ own + self._K2 @ w
            return self._split(self._clip(u)), None
        if state is None or episode_starts(episode_start):
            xi = np.zeros(self._n_xi)
        else:
            xi = np.asarray(state, dtype=float)
            if xi.shape != (self._n_xi,):
                raise ValidationError(
                    f"state has shape {xi.shape}; expected ({self._n_xi},) (the stacked "
                    "observer states)"
                )
        y = own if self._C is None else self._C @ own
        u = self._clip(self._K1 @ xi + self._K2 @ w)
        nxt = self._Phi @ xi + self._Gu @ u + self._Gy @ y
        return self._split(u), nxt

    def __call__(self, observation: dict[str, Any]) -> dict[str, Array]:
        """Actions for ``observation``, advancing the policy's own observer state."""
        actions, self._state = self.predict(observation, self._state, self._state is None)
        return actions

    # --- helpers ---------------------------------------------------------------------------------

    def _gather(self, observation: dict[str, Any]) -> tuple[Array, Any]:
        if not isinstance(observation, dict):
            raise ValidationError(
                f"observations must be a mapping agent -> array; found {type(observation).__name__}"
            )
        try:
            parts = [observation[a] for a in self.agents]
        except KeyError as exc:
            raise ValidationError(
                f"observations: no observation for agent {exc.args[0]!r}; the reference "
                "controller needs all agents"
            ) from None
        raw = np.concatenate(parts)
        flat = raw.astype(np.float64, copy=False)
        if flat.shape != (self._obs_size,):
            raise ValidationError(
                f"observations have {flat.size} entries in all; expected {self._obs_size} "
                "(the env's observation layout)"
            )
        return flat, raw.dtype

    def _clip(self, u: Array) -> Array:
        b = self.action_bound
        return np.clip(u, -b, b)

    def _split(self, u: Array) -> dict[str, Array]:
        """The inputs ``u`` as the env's actions, ``u / action_scale``, per agent."""
        s = self._u_start
        a = u if self.action_scale == 1.0 else u / self.action_scale
        return {name: a[s[i] : s[i + 1]] for i, name in enumerate(self.agents)}


def check_model(actual: Any, model: Any) -> Any:
    """``model``, checked to be a Scenario whose agents match ``actual``'s names and sizes (the
    plant model a policy is built on: ReferencePolicy's and MPCOracle's ``model=``)."""
    from posc_env.model.scenario import Scenario

    if not isinstance(model, Scenario):
        raise ValidationError(f"model must be a Scenario; found {type(model).__name__}")
    if model.agent_names != actual.agent_names:
        raise ValidationError(
            f"model: agents {model.agent_names} do not match the env's {actual.agent_names}"
        )
    for a, b in zip(model.agents, actual.agents, strict=True):
        if (a.n, a.m, a.l) != (b.n, b.m, b.l):
            raise ValidationError(
                f"model: {a.name} has (n, m, l) = {(a.n, a.m, a.l)}; the env's has "
                f"{(b.n, b.m, b.l)}"
            )
    return model


def _check_observation(env: Any, feedback: str | None) -> None:
    if feedback == "state" and env.observation != "state":
        raise ValidationError(
            "state feedback needs x_i in the observations; build the env with "
            f"observation='state' (found observation={env.observation!r}) or use "
            "feedback='output'"
        )


def episode_starts(episode_start: Any) -> bool:
    """Whether an SB3-style ``episode_start`` (None, a bool, an array of them or a dict by
    agent) marks the start of an episode: any true entry."""
    if episode_start is None:
        return False
    if isinstance(episode_start, dict):
        return any(bool(v) for v in episode_start.values())
    return bool(np.any(episode_start))
