"""The PettingZoo shell around :class:`~posc_env.engine.Engine`."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv
from scipy.linalg import expm

from .disturbance import make_disturbance
from .engine import Engine
from .errors import ValidationError
from .scenario import Scenario
from .scenarios import paper
from .topology import Schedule
from .validation import Array, as_vector, check_choice, check_initial, check_positive_scalar

#: At most this many pieces (disturbance breakpoints, switching instants) per step on average.
MAX_PIECES_PER_STEP = 10_000
#: The pattern may grow to at most this size within an episode (errors squared stay finite).
MAX_PATTERN_GROWTH = 1e100

OBSERVATIONS = ("state", "output")
REFERENCES = ("generator", "none")
POSITIVITY = ("monitor", "terminate")


class PositiveConsensusEnv(ParallelEnv):
    """
    ## Description

    N heterogeneous *positive* linear agents ``x_i' = A_i x_i + B_i u_i + D_i d(t)``,
    ``y_i = C_i x_i`` (``A_i`` Metzler; ``B_i, C_i, D_i >= 0``; each agent its own order n_i and
    input size m_i) must reach an output consensus that follows the pattern
    ``y0(t) = C0 e^{A0 t} x00`` while every state stays nonnegative. Agents communicate over a
    switching set of undirected connected graphs and are hit by a nonnegative disturbance d(t).
    This is the problem of Li, Tang & Li, *Robust Positive Consensus for Heterogeneous
    Multi-agent Systems*; the default scenario is the paper's eight-agent example
    (:func:`posc_env.scenarios.paper`).

    With ``reference="generator"`` the env also runs the paper's distributed reference generator
    ``w_i' = A0 w_i + mu sum_j a_ij(t) (w_j - w_i)`` as the agents' communication layer; its
    average obeys the pattern, so ``x00`` is the mean of the ``w_i(0)`` in both modes.

    Time is continuous; the env samples it every ``dt`` seconds. Actions are held constant over
    a step (zero-order hold) and the step is integrated exactly with matrix exponentials, split
    at every switching instant and disturbance breakpoint that falls inside it.

    ## Agents

    ``possible_agents`` are the scenario's agent names (``agent_1`` ... ``agent_8`` for the
    paper, in the paper's numbering). All agents act simultaneously every step.

    ## Action Space

    Agent i: ``Box(-action_bound, action_bound, (m_i,), float32)``, the input ``u_i``. The
    default bound 1e3 is about five times the largest input the reference controller uses on
    the paper's scenario over 300 s. Finite actions outside the box are clipped and flagged with
    ``infos[agent]["action_clipped"]``; a NaN or infinite action raises ``ValueError``.

    ## Observation Space

    Agent i observes a float32 vector, the concatenation of (in this order):

    | part                               | size        | when                       | bounds   |
    |------------------------------------|-------------|----------------------------|----------|
    | own state ``x_i``                  | n_i         | ``observation="state"``    | (-inf, inf) |
    | own output ``y_i = C_i x_i``       | l           | ``observation="output"``   | (-inf, inf) |
    | generator state ``w_i``            | n0          | ``reference="generator"``  | (-inf, inf) |
    | generator output ``C0 w_i``        | l           | ``reference="generator"``  | (-inf, inf) |
    | ``sum_j a_ij(t) (y_j - y_i)``      | l           | always                     | (-inf, inf) |
    | degree of i in the active graph    | 1           | always                     | [0, N-1] |

    The neighbourhood terms use the graph active at the observation time. Bounds are infinite
    because the pattern may grow without bound (the paper's grows like e^{0.01 t}) and, with
    ``positivity="monitor"``, states may go negative. Paper scenario, per agent type:

    | agents     | n_i | m_i | state+generator | output+generator | state, none | output, none |
    |------------|-----|-----|-----------------|------------------|-------------|--------------|
    | 1, 2, 7    | 3   | 1   | 3+2+1+1+1 = 8   | 1+2+1+1+1 = 6    | 3+1+1 = 5   | 1+1+1 = 3    |
    | 3, 4       | 2   | 1   | 2+2+1+1+1 = 7   | 6                | 4           | 3            |
    | 5, 6, 8    | 2   | 1   | 7               | 6                | 4           | 3            |

    ``state()`` (for centralised critics) is ``[x_1, ..., x_N, w_1, ..., w_N (if generator),
    y0(t), t]`` in ``state_space`` (float32, unbounded).

    ## Rewards

    ``r_i = -(||e_i||^2 + positivity_weight * v_i^2) * dt`` evaluated at the end of the step,
    with ``e_i = y_i - y0(t)`` and ``v_i = max(0, -min_k x_i[k])`` the size of agent i's most
    negative state component. Summed over an episode it approximates ``-∫||e_i||^2 dt`` plus the
    positivity penalty. ``positivity_weight`` defaults to 100.

    ## Starting State

    ``x_i(0)`` uniform in the scenario's ``x0_range`` ([0, 7] for the paper), drawn from the
    env's generator ``self.np_random``; ``w_i(0)`` the scenario's (paper: ``col(i - 0.5, i)``);
    a random switching schedule is drawn from the same generator. ``reset(options=...)``
    overrides ``"x0"`` and/or ``"w0"`` with mappings ``{agent: array}`` (nonnegative, right
    size; agents left out keep their default).

    ## Episode End

    - Truncation: after ``max_cycles`` steps (``t = max_cycles * dt``); all agents at once.
    - Termination (``positivity="terminate"`` only): at the first step that ends with a state
      component below ``-positivity_tol``; all agents at once. With ``"monitor"`` states evolve
      freely and violations are only recorded.

    ``infos[agent]`` holds ``"t"``, ``"x"`` (true state), ``"y"``, ``"y0"``, ``"e"``, ``"d"``
    (disturbance at t), ``"graph"`` (active graph index), ``"positivity_violation"`` (``v_i``)
    and ``"action_clipped"``.

    ## Arguments

    ```python
    posc_env.parallel_env(scenario="paper", dt=0.1, max_cycles=3000, disturbance=None,
                          observation="state", reference="generator", positivity="monitor",
                          positivity_weight=100.0, positivity_tol=1e-9, action_bound=1e3,
                          render_mode=None)
    ```

    - ``scenario``: ``"paper"`` or a :class:`~posc_env.scenario.Scenario`.
    - ``dt``: sampling period in seconds. ``max_cycles``: steps per episode.
    - ``disturbance``: ``None`` (the scenario's), ``"none"``, ``"abs_sin"``, a spec mapping, a
      :class:`~posc_env.disturbance.Disturbance` or a callable ``t -> (q,)``.
    - ``observation``, ``reference``, ``positivity``: the modes above.
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (needs the ``render`` extra).

    ## Version History

    - v0: initial version.
    """

    metadata = {
        "name": "posc_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario | str = "paper",
        dt: float = 0.1,
        max_cycles: int = 3000,
        disturbance: Any = None,
        observation: str = "state",
        reference: str = "generator",
        positivity: str = "monitor",
        positivity_weight: float = 100.0,
        positivity_tol: float = 1e-9,
        action_bound: float = 1e3,
        render_mode: str | None = None,
    ) -> None:
        if isinstance(scenario, str):
            check_choice(scenario, "scenario", ("paper",))
            scenario = paper()
        elif not isinstance(scenario, Scenario):
            raise ValidationError(
                f"scenario must be 'paper' or a Scenario; found {type(scenario).__name__}"
            )
        self.scenario = scenario
        self.dt = check_positive_scalar(dt, "dt")
        if (
            isinstance(max_cycles, bool)
            or not isinstance(max_cycles, (int, np.integer))
            or max_cycles < 1
        ):
            raise ValidationError(f"max_cycles must be a positive integer; found {max_cycles!r}")
        self.max_cycles = int(max_cycles)
        self.observation = check_choice(observation, "observation", OBSERVATIONS)
        self.reference = check_choice(reference, "reference", REFERENCES)
        self.positivity = check_choice(positivity, "positivity", POSITIVITY)
        self.positivity_weight = check_positive_scalar(
            positivity_weight, "positivity_weight", allow_zero=True
        )
        self.positivity_tol = check_positive_scalar(
            positivity_tol, "positivity_tol", allow_zero=True
        )
        self.action_bound = check_positive_scalar(action_bound, "action_bound")
        if render_mode is not None:
            check_choice(render_mode, "render_mode", tuple(self.metadata["render_modes"]))
        self.render_mode = render_mode
        dist = scenario.disturbance if disturbance is None else disturbance
        self.disturbance = make_disturbance(dist, scenario.agents[0].q)
        self._check_resolution()
        self.engine = Engine(scenario, self.disturbance)
        self._pattern_step = self.engine.pattern_matrix(self.dt)

        self.possible_agents = scenario.agent_names
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._build_layout()
        self._renderer: Any = None
        self._np_random: np.random.Generator | None = None
        self._t = 0.0
        self._k = 0

    def _check_resolution(self) -> None:
        """Reject a ``dt`` that would split every step into too many pieces, and episodes in
        which the pattern overflows (both found by fuzzing: a hang, and NaN errors)."""
        for what, scale in (
            ("disturbance", self.disturbance.time_scale),
            ("switching signal", self.scenario.switching.time_scale),
        ):
            if self.dt / scale > MAX_PIECES_PER_STEP:
                raise ValidationError(
                    f"dt = {self.dt:g} spans {self.dt / scale:.3g} periods of the {what} "
                    f"(time scale {scale:g} s); at most {MAX_PIECES_PER_STEP} pieces per step "
                    "are supported: use a smaller dt"
                )
        horizon = self.dt * self.max_cycles
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            growth = float(np.abs(expm(self.scenario.pattern.A0 * horizon)).max())
        if not np.isfinite(growth) or growth > MAX_PATTERN_GROWTH:
            raise ValidationError(
                f"the pattern grows by more than {MAX_PATTERN_GROWTH:g} within the episode "
                f"(dt * max_cycles = {horizon:g} s, e^(A0 T) reaches {growth:.3g}); use a "
                "shorter episode"
            )

    # --- spaces -----------------------------------------------------------------------------

    def _build_layout(self) -> None:
        sc, eng = self.scenario, self.engine
        N, n0, l = sc.n_agents, sc.pattern.n0, sc.pattern.l
        own = eng.n if self.observation == "state" else np.full(N, l)
        gen = (n0 + l) if self.reference == "generator" else 0
        sizes = own + gen + l + 1
        self._obs_start = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        starts = self._obs_start[:-1]
        # Index maps from the stacked quantities into one flat observation buffer.
        if self.observation == "state":
            self._idx_own = np.concatenate(
                [np.arange(s, s + n) for s, n in zip(starts, eng.n, strict=True)]
            )
        else:
            self._idx_own = (starts[:, None] + np.arange(l)).ravel()
        base = starts + own
        if gen:
            self._idx_w = (base[:, None] + np.arange(n0)).ravel()
            self._idx_c0w = (base[:, None] + n0 + np.arange(l)).ravel()
        self._idx_nb = (base[:, None] + gen + np.arange(l)).ravel()
        self._idx_deg = base + gen + l
        self._degrees = [g.degrees for g in sc.graphs]
        names = self.possible_agents
        self._obs_slices = [
            (a, int(self._obs_start[i]), int(self._obs_start[i + 1])) for i, a in enumerate(names)
        ]
        self._x_slices = [
            (a, int(eng.x_start[i]), int(eng.x_start[i + 1])) for i, a in enumerate(names)
        ]
        self._act_shapes = [(int(m),) for m in eng.m]
        self._no_clip = np.zeros(N, dtype=bool)
        self._no_clip.setflags(write=False)
        self._obs_spaces = {}
        self._act_spaces = {}
        for i, a in enumerate(self.possible_agents):
            low = np.full(sizes[i], -np.inf, dtype=np.float32)
            high = np.full(sizes[i], np.inf, dtype=np.float32)
            low[-1], high[-1] = 0.0, float(N - 1)
            self._obs_spaces[a] = gymnasium.spaces.Box(low, high, dtype=np.float32)
            self._act_spaces[a] = gymnasium.spaces.Box(
                -self.action_bound, self.action_bound, (int(eng.m[i]),), dtype=np.float32
            )
        state_dim = int(eng.n.sum()) + (N * n0 if gen else 0) + l + 1
        self.state_space = gymnasium.spaces.Box(-np.inf, np.inf, (state_dim,), dtype=np.float32)

    @property
    def np_random(self) -> np.random.Generator:
        """The env's one random generator (initial states, random switching); seeded by reset."""
        if self._np_random is None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random()
        return self._np_random

    @property
    def schedule(self) -> Schedule:
        """This episode's switching schedule (drawn at reset from ``np_random``)."""
        return self._schedule

    def observation_layout(self, agent: str) -> dict[str, slice]:
        """Where each part sits in ``agent``'s observation vector.

        Keys: ``"x"`` (state mode) or ``"y"`` (output mode); ``"w"`` and ``"c0w"`` (generator
        mode); ``"neighbours"`` (``sum_j a_ij (y_j - y_i)``) and ``"degree"``.
        """
        i = self._index[agent]
        sc = self.scenario
        own = int(self.engine.n[i]) if self.observation == "state" else sc.pattern.l
        parts = [("x" if self.observation == "state" else "y", own)]
        if self.reference == "generator":
            parts += [("w", sc.pattern.n0), ("c0w", sc.pattern.l)]
        parts += [("neighbours", sc.pattern.l), ("degree", 1)]
        out, k = {}, 0
        for key, size in parts:
            out[key] = slice(k, k + size)
            k += size
        return out

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._act_spaces[agent]

    # --- episode ----------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Array], dict[str, Any]]:
        if seed is not None or self._np_random is None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        options = {} if options is None else options
        if not isinstance(options, dict):
            raise ValidationError(
                f"reset options must be a mapping; found {type(options).__name__}"
            )
        unknown = set(options) - {"x0", "w0"}
        if unknown:  # a warning, not an error: generic tools pass options of their own
            gymnasium.logger.warn(
                f"reset options: ignoring unknown key(s) {sorted(unknown)}; this env reads "
                "'x0' and 'w0'"
            )
        sc, eng = self.scenario, self.engine
        lo, hi = sc.x0_range
        x = self._np_random.uniform(lo, hi, size=int(eng.n.sum()))
        W = np.array(sc.w0, dtype=float)
        if "x0" in options:
            for name, value, i in self._per_agent(options["x0"], "x0"):
                s, e = eng.x_start[i], eng.x_start[i + 1]
                v = as_vector(value, f"options['x0'][{name!r}]", "", size=e - s)
                check_initial(v, f"options['x0'][{name!r}]")
                x[s:e] = v
        if "w0" in options:
            for name, value, i in self._per_agent(options["w0"], "w0"):
                v = as_vector(value, f"options['w0'][{name!r}]", "", size=sc.pattern.n0)
                check_initial(v, f"options['w0'][{name!r}]")
                W[i] = v
        self._schedule = sc.switching.schedule(self._np_random)
        self._x = x
        self._W = W
        self._x0 = W.mean(axis=0)
        self._t = 0.0
        self._k = 0
        self.agents = list(self.possible_agents)
        self._agent_set = set(self.agents)
        self._clipped = self._no_clip
        self._graph = self._schedule.graph_at(0.0)
        obs, infos, _ = self._observe()
        if self.render_mode is not None:
            self._history = [(0.0, infos)]
            if self.render_mode == "human":
                self.render()
        return obs, infos

    def _per_agent(self, mapping: Any, key: str) -> list[tuple[str, Any, int]]:
        if not isinstance(mapping, dict):
            raise ValidationError(
                f"options[{key!r}] must be a mapping agent -> array; found {type(mapping).__name__}"
            )
        out = []
        for name, value in mapping.items():
            if name not in self._index:
                raise ValidationError(f"options[{key!r}]: unknown agent {name!r}")
            out.append((name, value, self._index[name]))
        return out

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if not self.agents:
            raise ValidationError("step() called on a finished episode; call reset() first")
        u = self._stack_actions(actions)
        eng, t, h = self.engine, self._t, self.dt
        self._x = eng.step_agents(self._x, u, t, h)
        if self.reference == "generator":
            self._W = eng.step_generator(self._W, t, h, self._schedule)
        self._x0 = self._pattern_step @ self._x0
        self._k += 1
        self._t = self._k * h
        self._graph = self._schedule.graph_at(self._t)
        obs, infos, (sq_err, viol) = self._observe()
        r = -(sq_err + self.positivity_weight * viol**2) * h
        rewards = dict(zip(self.agents, r.tolist(), strict=True))
        dead = self.positivity == "terminate" and bool((viol > self.positivity_tol).any())
        trunc = self._k >= self.max_cycles
        terminations = dict.fromkeys(self.agents, dead)
        truncations = dict.fromkeys(self.agents, trunc and not dead)
        if self.render_mode is not None:
            self._history.append((self._t, infos))
            if self.render_mode == "human":
                self.render()
        if dead or trunc:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _stack_actions(self, actions: dict[str, Any]) -> Array:
        if not isinstance(actions, dict):
            raise ValidationError(
                f"actions must be a mapping agent -> array; found {type(actions).__name__}"
            )
        if actions.keys() != self._agent_set:
            missing = [a for a in self.agents if a not in actions]
            extra = sorted(set(actions) - self._agent_set, key=str)
            raise ValidationError(
                f"actions: missing agent(s) {missing}, unexpected key(s) {extra}"
                if missing
                else f"actions: unexpected key(s) {extra}"
            )
        vals = [actions[a] for a in self.possible_agents]
        u = None
        # Fast path: every action already an array of the right shape.
        if all(
            type(v) is np.ndarray and v.shape == s
            for v, s in zip(vals, self._act_shapes, strict=True)
        ):
            try:
                u = np.concatenate(vals, dtype=np.float64)
            except (TypeError, ValueError):
                u = None
        if u is None:
            u = np.concatenate(
                [
                    self._one_action(a, v, s)
                    for a, v, s in zip(self.possible_agents, vals, self._act_shapes, strict=True)
                ]
            )
        if not np.isfinite(u).all():
            eng = self.engine
            bad = next(
                a
                for i, a in enumerate(self.possible_agents)
                if not np.isfinite(u[eng.u_start[i] : eng.u_start[i + 1]]).all()
            )
            raise ValidationError(
                f"{bad}: action contains NaN or infinite values: {actions[bad]!r}"
            )
        b = self.action_bound
        if np.abs(u).max() > b:
            self._clipped = np.logical_or.reduceat(np.abs(u) > b, self.engine.u_start[:-1])
            u = np.clip(u, -b, b)
        else:
            self._clipped = self._no_clip
        return u

    @staticmethod
    def _one_action(agent: str, value: Any, shape: tuple[int]) -> Array:
        """Check and convert one agent's action (the slow path, with the error messages)."""
        try:
            ui = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValidationError(f"{agent}: action is not numeric: {value!r}") from None
        if ui.shape != shape:
            if ui.size == shape[0] and ui.ndim <= 1:
                return ui.reshape(shape)
            raise ValidationError(f"{agent}: action has shape {ui.shape}; expected {shape}")
        return ui

    # --- observations -------------------------------------------------------------------------

    def _observe(self) -> tuple[dict[str, Array], dict[str, Any], tuple[Array, Array]]:
        eng, x, W = self.engine, self._x, self._W
        Y = eng.outputs(x)
        y0 = self.scenario.pattern.C0 @ self._x0
        E = Y - y0
        buf = np.empty(self._obs_start[-1], dtype=np.float32)
        buf[self._idx_own] = x if self.observation == "state" else Y.ravel()
        if self.reference == "generator":
            buf[self._idx_w] = W.ravel()
            buf[self._idx_c0w] = (W @ self.scenario.pattern.C0.T).ravel()
        buf[self._idx_nb] = (self.engine.neighbour_matrix(self._graph) @ Y).ravel()  # -L y
        buf[self._idx_deg] = self._degrees[self._graph]
        obs = {a: buf[s:e] for a, s, e in self._obs_slices}
        viol = eng.most_negative(x)
        d = self.disturbance(self._t)
        t, g = self._t, self._graph
        infos = {
            a: {
                "t": t,
                "x": x[s:e],
                "y": y,
                "y0": y0,
                "e": err,
                "d": d,
                "graph": g,
                "positivity_violation": v,
                "action_clipped": c,
            }
            for (a, s, e), y, err, v, c in zip(
                self._x_slices, Y, E, viol.tolist(), self._clipped.tolist(), strict=True
            )
        }
        return obs, infos, ((E * E).sum(axis=1), viol)

    def state(self) -> Array:
        parts = [self._x]
        if self.reference == "generator":
            parts.append(self._W.ravel())
        parts += [self.scenario.pattern.C0 @ self._x0, [self._t]]
        return np.concatenate(parts).astype(np.float32)

    # --- rendering ----------------------------------------------------------------------------

    def render(self) -> Array | None:
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; pass render_mode="
                "'rgb_array' or 'human' to the env"
            )
            return None
        if self._renderer is None:
            from .render import Renderer

            self._renderer = Renderer(self.scenario, human=self.render_mode == "human")
        frame = self._renderer.draw(getattr(self, "_history", []), self._graph)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
