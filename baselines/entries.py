"""The benchmark's rows: the policies it evaluates, and the env config they run on.

Zero input and local consensus (:mod:`posc_env.policies`), the reference controller's variants
(:class:`posc_env.policies.reference.ReferencePolicy`: output and state feedback, designed,
published and sampled gains) and the RL rows of :data:`LEARNERS` from their checkpoints, each
also inside the positivity shield where the learner asks for it. ``python -m baselines.compare``
(the benchmark) and :mod:`baselines.suite` (the task suite) evaluate the same
:func:`all_entries`; on a suite task with checkpoints of its own (``checkpoints/<task>/``,
``python -m train.tasks``) :func:`task_entries` points the RL rows at those.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from posc_env.envs import configs
from posc_env.errors import ValidationError
from posc_env.policies import CONSENSUS_GAIN, ConsensusPolicy, ZeroPolicy
from posc_env.rl.checkpoint import env_arguments, read_json

#: The env config every policy is evaluated on (and the train scripts train on).
CONFIG = "bench-v0"
#: The shipped RL checkpoints.
SHIPPED = "checkpoints"


def env_config(scenario: str = "paper") -> dict[str, Any]:
    """The benchmark's env keyword arguments (:data:`CONFIG`) on ``scenario``."""
    return {**configs.get(CONFIG), "scenario": scenario}


@dataclass(frozen=True)
class Entry:
    """One row of the table: a name and how to build its policy (or policies) for an env."""

    key: str
    label: str
    kind: str  # "heuristic" | "reference" | "rl"
    build: Any  # env -> policy, or list of (seed, env -> policy) for RL
    shield: bool = False  # run inside the positivity shield
    #: A bound, not a contender (the centralised MPC that knows the plant): the suite reports
    #: every policy's share of the gap closed between the anchor and this row's J.
    oracle: bool = False


@dataclass(frozen=True)
class Learner:
    """One RL method of the benchmark: a row (and a shielded row) from the checkpoints
    ``<root>/<key>_s<seed>``, trained by ``python -m <script> --seed <seed> <args>`` and loaded
    by the function ``load`` names (``"module:function"``, called as ``load(folder, env)``).

    A new RL row is one entry of :data:`LEARNERS`; every table, the suite and ``--retrain``
    follow it.
    """

    key: str
    name: str  # "PPO": the label is "PPO (shared, 3 seeds)", "PPO + shield (shared, 3 seeds)"
    script: str  # "train.ppo"
    args: tuple[str, ...] = ()
    quick: tuple[str, ...] = ()  # extra arguments of --quick (a tiny budget)
    load: str = "posc_env.rl.sb3:load_checkpoint"
    sharing: str = "shared"
    shield: bool = True  # also a row of the same policies inside the positivity shield

    def label(self, seeds: int, shield: bool = False) -> str:
        plus = " + shield" if shield else ""
        return f"{self.name}{plus} ({self.sharing}, {seeds} seeds)"

    def loader(self) -> Any:
        import importlib

        module, _, fn = self.load.partition(":")
        return getattr(importlib.import_module(module), fn)

    def command(self, seed: int) -> list[str]:
        """``python -m <script> --seed <seed> <args>`` (this interpreter), the start of every
        training run of this learner."""
        import sys

        return [sys.executable, "-m", self.script, "--seed", str(seed), *self.args]


def run_training(kids: Any, cmd: list[str], folder: Path, cwd: Path, capture: bool) -> float:
    """Run the training command ``cmd`` (writing ``folder``) as a child of ``kids`` (a
    :class:`scripts.cli.Children`) from ``cwd``; its wall time from ``folder/config.json``. A
    failed run raises one line naming the command and its exit status (and, with ``capture``,
    the last line of its stderr)."""
    done = kids.run(cmd, cwd=cwd, capture=capture)
    if done.returncode != 0:
        tail = (done.stderr or "").strip().splitlines()[-1:] if capture else []
        raise ValidationError(
            f"training failed ({' '.join(cmd[1:])}): exit {done.returncode}"
            + (f": {tail[0]}" if tail else "")
        )
    return float(read_json(folder / "config.json")["wall_time_s"])


#: train.mappo's tiny budget for --quick: 2 batches of 4 copies x 8 steps (512 agent-steps).
MARL_QUICK = ("--total-timesteps", "512", "--num-envs", "4", "--rollout-steps", "8",
              "--minibatch-size", "16", "--num-epochs", "2")  # fmt: skip
#: The RL rows of the benchmark, in table order.
LEARNERS = (
    Learner(
        "ppo",
        "PPO",
        "train.ppo",
        quick=("--total-timesteps", "2048", "--n-steps", "64", "--batch-size", "256"),
    ),
    Learner(  # positivity as a constraint: PPO-Lagrangian, cost budget 0 (train.lagrangian)
        "ppo_lag",
        "PPO-Lagrangian",
        "train.ppo",
        args=("--lagrangian", "true", "--exp-name", "ppo_lag"),
        quick=("--total-timesteps", "2048", "--n-steps", "64", "--batch-size", "256"),
    ),
    Learner(
        "sac",
        "SAC",
        "train.sac",
        quick=("--total-timesteps", "1024", "--learning-starts", "256", "--batch-size", "64"),
    ),
    Learner(  # TorchRL's multi-agent PPO, critic on the global state (posc_env.rl.marl)
        "mappo",
        "MAPPO",
        "train.mappo",
        quick=MARL_QUICK,
        load="posc_env.rl.marl:load_checkpoint",
        sharing="shared per type",
        shield=False,
    ),
    Learner(  # the same with a critic on the agent's own observation
        "ippo",
        "IPPO",
        "train.mappo",
        args=("--critic", "local"),
        quick=MARL_QUICK,
        load="posc_env.rl.marl:load_checkpoint",
        sharing="shared per type",
        shield=False,
    ),
    Learner(  # a correction on top of the certified reference, behind the shield
        "residual",
        "PPO residual on reference",
        "train.ppo",
        args=("--residual", "--exp-name", "residual", "--total-timesteps", "300000"),
        quick=("--total-timesteps", "2048", "--n-steps", "64", "--batch-size", "256"),
        load="posc_env.rl.residual:load_residual",
        shield=False,  # the shield is part of the policy
    ),
    Learner(
        "ppo_ind",
        "PPO",
        "train.ppo",
        args=("--mode", "independent", "--exp-name", "ppo_ind", "--total-timesteps", "32768"),
        quick=("--total-timesteps", "2048", "--n-steps", "64", "--batch-size", "64"),
        sharing="independent",
        shield=False,
    ),
)


def reference_entries(published: bool = True) -> tuple[list[Entry], str | None]:
    """The reference controller's four variants (or none, with the reason); without
    ``published`` gains (a scenario other than the paper's) the two with designed gains."""
    try:
        from posc_env.policies.reference import ReferencePolicy
    except ImportError as exc:  # pragma: no cover - depends on the control extra
        return [], f"reference controller unavailable: {exc}"
    out = []
    for fb in ("output", "state"):
        for gains in ("designed", "published") if published else ("designed",):
            out.append(
                Entry(
                    f"reference_{fb}_{gains}",
                    f"reference, {fb} fb, {gains} gains",
                    "reference",
                    lambda env, g=gains, f=fb: ReferencePolicy(env, gains=g, feedback=f),
                )
            )
    for fb in ("output", "state"):  # discrete-time gains for the env's dt (design(..., dt=))
        out.append(
            Entry(
                f"reference_{fb}_sampled",
                f"reference, {fb} fb, sampled design",
                "reference",
                lambda env, f=fb: ReferencePolicy(env, gains=sampled_design(env, f), feedback=f),
            )
        )
    return out, None


def sampled_design(env: Any, feedback: str) -> Any:
    """``design(env.scenario, feedback, dt=env.dt)``: gains positive by certificate at the env's
    dt (:mod:`posc_env.control.sampled`)."""
    from posc_env.control import design

    return design(env.scenario, feedback=feedback, dt=env.dt)


def rl_entries(ckpt_root: Path, seeds: int, env: dict[str, Any]) -> list[Entry]:
    """The RL rows of :data:`LEARNERS` from ``ckpt_root/<key>_s<seed>``, each checked to be
    trained on ``env``; then the same policies inside the shield."""
    out = [
        Entry(
            learner.key, learner.label(seeds), "rl", learner_builds(learner, ckpt_root, seeds, env)
        )
        for learner in LEARNERS
    ]
    for learner, e in zip(LEARNERS, list(out), strict=True):
        if not learner.shield:
            continue
        label = learner.label(len(e.build), shield=True)
        out.append(Entry(f"{learner.key}_shield", label, "rl", e.build, shield=True))
    return out


def learner_builds(learner: Learner, root: Path, seeds: int, env: dict[str, Any]) -> list:
    """``(seed, env -> policy)`` for the checkpoints ``root/<key>_s<seed>`` of ``learner``,
    each checked to exist and to be trained on ``env``."""
    load = learner.loader()
    builds = []
    for s in range(seeds):
        folder = root / f"{learner.key}_s{s}"
        if not (folder / "config.json").is_file():
            raise ValidationError(
                f"checkpoint {folder} not found; train it with `python -m {learner.script} "
                f"--seed {s} {' '.join(learner.args)}{' ' if learner.args else ''}"
                f"--save-dir {folder}` or run `python -m baselines.compare --retrain`"
            )
        cfg = read_json(folder / "config.json")
        if not same_env(cfg["env"], env):
            raise ValidationError(
                f"checkpoint {folder} was trained on env {cfg['env']}; the benchmark "
                f"evaluates on {env}"
            )
        builds.append((s, lambda env, f=folder, load=load: load(f, env)))
    return builds


def task_entries(
    entries: list[Entry], ckpt_root: Path, seeds: int, task: str, env: dict[str, Any]
) -> tuple[list[Entry], dict[str, str]]:
    """``entries`` for the suite task ``task`` (env config ``env``): each RL row (and its
    shielded twin) reads ``ckpt_root/<task>/<key>_s<seed>`` where those checkpoints exist
    (trained on the task by ``python -m train.tasks``), else keeps its own (bench-v0's); and
    the folder each RL row reads, by key."""
    own = ckpt_root / task
    trained = {k: v for k, v in env.items() if k != "disturbance"}
    by_key = {learner.key: learner for learner in LEARNERS}
    out, where = [], {}
    for e in entries:
        learner = by_key.get(e.key.removesuffix("_shield")) if e.kind == "rl" else None
        if learner is None:
            out.append(e)
            continue
        if all((own / f"{learner.key}_s{s}" / "config.json").is_file() for s in range(seeds)):
            e = replace(e, build=learner_builds(learner, own, seeds, trained))
            where[e.key] = str(own)
        else:
            where[e.key] = str(ckpt_root)
        out.append(e)
    return out, where


def own_folder(where: dict[str, str], ckpt_root: Path) -> str | None:
    """The task's own checkpoint folder among the folders :func:`task_entries` says its RL
    rows read, or None when they all read ``ckpt_root`` (bench-v0's)."""
    return next((v for v in where.values() if v != str(ckpt_root)), None)


#: Learners that have no row on a task, by learner key and task, with the reason (the suite's
#: "n/a" says it; ``python -m train.tasks`` does not train them there).
LEFT_OUT: dict[str, dict[str, str]] = {
    "ppo_ind": {
        t: "independent learners are one SB3 model per agent: on this scenario that is "
        f"{t.split('-')[1]} models acting in every step and stored in every checkpoint"
        for t in ("random-32", "random-128")
    },
}


def same_env(trained: dict[str, Any], bench: dict[str, Any]) -> bool:
    """Whether a checkpoint's env config is the benchmark's: the same keyword arguments, and the
    same scenario (by name, or by the content of the scenario files they name)."""
    trained, bench = env_arguments(trained), env_arguments(bench)
    if {k: v for k, v in trained.items() if k != "scenario"} != {
        k: v for k, v in bench.items() if k != "scenario"
    }:
        return False
    a, b = trained.get("scenario"), bench.get("scenario")
    if a == b or "paper" in (a, b):
        return a == b
    from posc_env.scenarios import to_dict

    try:
        return to_dict(configs.scenario(a)) == to_dict(configs.scenario(b))
    except ValidationError:
        return False


def oracle_entry(horizon: int | None = None) -> Entry:
    """The suite's bound: :class:`~posc_env.policies.mpc.MPCOracle`, the centralised MPC told
    the episode's true plant, state and future disturbance (``disturbance="true"``), hard
    ``x >= 0`` on its predictions and the env's input box. Flagged ``oracle``: the suite builds
    it afresh on every episode's env (it reads that env's state and models its plant) and
    scores every policy's share of the gap closed between the anchor and it."""
    from posc_env.policies.mpc import DEFAULT_HORIZON, MPCOracle

    H = DEFAULT_HORIZON if horizon is None else horizon

    def build(env: Any) -> MPCOracle:
        return MPCOracle(env, horizon=H, disturbance="true")

    label = f"MPC oracle (centralised, true plant and disturbance, H = {H}; a bound)"
    return Entry("mpc-oracle", label, "oracle", build, oracle=True)


def all_entries(
    ckpt_root: Path, seeds: int, env: dict[str, Any], published: bool = True
) -> tuple[list[Entry], list[str]]:
    notes = []
    entries = [
        Entry("zero", "zero input", "heuristic", ZeroPolicy),
        Entry(
            "consensus",
            f"consensus, k = {CONSENSUS_GAIN:g}",
            "heuristic",
            ConsensusPolicy,
        ),
    ]
    ref, why = reference_entries(published)
    entries += ref
    if why:
        notes.append(why)
    entries += rl_entries(ckpt_root, seeds, env)
    return entries, notes
