"""What train.ppo and train.sac share: the env factory, seeding, saving, provenance.

Both train on the benchmark config ``posc_env.envs.configs.get("bench-v0")`` by default (see
:mod:`posc_env.envs.configs`), on the paper's scenario or any scenario file (``--scenario
my.yaml``).
A run saves to ``runs/<run name>/`` unless ``--save-dir`` names a folder; the benchmark
(``python -m baselines.compare``) loads ``checkpoints/<algo>_s<seed>``, which only
``--save-dir checkpoints/<algo>_s<seed>`` replaces.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

import posc_env
from posc_env.cli import field_docs, parse_args  # noqa: F401 (the scripts' command line)
from posc_env.envs import configs
from posc_env.errors import ValidationError

#: The benchmark env the scripts train on by default (``posc_env.envs.configs`` ``"bench-v0"``).
BENCH_ENV: dict[str, Any] = configs.get("bench-v0")

#: Input magnitude that the policy's action 1.0 stands for. The reference controller's largest
#: input on the benchmark config is 16.4 (output feedback; 14.1 with state feedback); 20 covers
#: it, whereas the env's own bound (1e3) would make almost every action of an untrained policy a
#: kick of hundreds.
ACTION_SCALE = 20.0

REPO = Path(__file__).resolve().parent.parent


# --- env, seeding, provenance ---------------------------------------------------------------------


def disturbances(spec: str, n_envs: int) -> list[str]:
    """Per-copy disturbance: ``"mixed"`` alternates ``"none"`` and ``"abs_sin"``."""
    if spec == "mixed":
        return ["none" if k % 2 == 0 else "abs_sin" for k in range(n_envs)]
    return [spec] * n_envs


def env_kwargs(args: Any) -> dict[str, Any]:
    """The env keyword arguments a run's ``Args`` describe (disturbance aside)."""
    return {
        "scenario": args.scenario,
        "dt": args.dt,
        "max_cycles": args.max_cycles,
        "observation": args.observation,
        "reference": args.reference,
        "positivity": args.positivity,
    }


#: From this many env copies on, ``--vector-env auto`` trains through the batched adapter: the
#: bench's PPO rows, 1.2x at 16 copies with these scripts' update-bound settings and 5x when
#: rollouts dominate; with the 2 copies of the shipped checkpoints the two are alike.
VECTOR_FROM = 8


def use_vector_env(args: Any) -> bool:
    """Whether ``args.vector_env`` ('auto', 'true' or 'false') picks the batched adapter."""
    value = str(getattr(args, "vector_env", "false")).lower()
    if value not in ("auto", "true", "false"):
        raise ValidationError(
            f"vector_env must be 'auto', 'true' or 'false'; found {args.vector_env!r}"
        )
    if getattr(args, "residual", False):  # the residual wrapper acts on ParallelEnvs
        if value == "true":
            raise ValidationError("residual: --vector-env true is not supported; use false/auto")
        return False
    return value == "true" or (value == "auto" and args.n_envs >= VECTOR_FROM)


def resolved_env(args: Any) -> dict[str, Any]:
    """:func:`env_kwargs` with the scenario file read, checked by building one env.

    Every invalid value (``--dt -1``, an unknown ``--observation``, a broken scenario file)
    fails here, before anything is written.
    """
    kwargs = configs.resolve(env_kwargs(args))
    posc_env.parallel_env(**kwargs)
    return kwargs


def make_vec_env(args: Any, kwargs: dict[str, Any] | None = None) -> Any:
    """The parameter-sharing VecEnv of ``args.n_envs`` env copies (one slot per agent), normalised.

    ``kwargs``: the env keyword arguments (default :func:`resolved_env`).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from posc_env.rl.sb3 import SharedPolicyVecEnv

    kwargs = resolved_env(args) if kwargs is None else kwargs
    dists = disturbances(args.disturbance, args.n_envs)
    scale = {"action_scale": args.action_scale, "reward_scale": args.reward_scale}
    if use_vector_env(args):
        counts = {d: dists.count(d) for d in dict.fromkeys(dists)}
        venv = SharedPolicyVecEnv(
            [posc_env.vector_env(n, disturbance=d, **kwargs) for d, n in counts.items()],
            **scale,
        )
    else:
        envs = [posc_env.parallel_env(disturbance=d, **kwargs) for d in dists]
        if getattr(args, "residual", False):  # corrections to the certified reference
            from posc_env.rl.residual import ResidualEnv, reference_design

            design = reference_design(envs[0])
            envs = [ResidualEnv(e, design) for e in envs]
        venv = SharedPolicyVecEnv(envs, **scale)
    venv.seed(args.seed)
    if args.normalize:
        venv = VecNormalize(
            venv, norm_obs=True, norm_reward=args.norm_reward, clip_obs=10.0, gamma=args.gamma
        )
    return venv


def seed_everything(seed: int, threads: int = 1) -> None:
    """Seed python, numpy and torch, and pin torch to ``threads`` CPU threads."""
    import torch

    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 (SB3 and torch helpers read the legacy global)
    torch.manual_seed(seed)
    torch.set_num_threads(threads)


def git_commit() -> dict[str, Any]:
    """The commit the code came from, and whether the tree had uncommitted changes."""

    def run(*cmd: str) -> str:
        try:
            return subprocess.run(
                cmd, cwd=REPO, capture_output=True, text=True, check=True, timeout=10
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    status = run("git", "status", "--porcelain", "--", "posc_env", "train")
    return {"commit": run("git", "rev-parse", "HEAD") or None, "dirty": bool(status)}


def run_name(args: Any, algo: str) -> str:
    """CleanRL's run name: scenario, algorithm, experiment, seed, time."""
    scenario = Path(str(args.scenario)).stem
    return f"{scenario}__{algo}__{args.exp_name}__{args.seed}__{int(time.time())}"


def make_logger(args: Any, save_dir: Path, tb_dir: Path) -> Any:
    """SB3 logger writing progress.csv next to the checkpoint and TensorBoard to ``tb_dir``."""
    from stable_baselines3.common.logger import Logger, make_output_format

    save_dir.mkdir(parents=True, exist_ok=True)
    formats = [make_output_format("csv", str(save_dir))]
    if args.tensorboard:
        tb_dir.mkdir(parents=True, exist_ok=True)
        formats.append(make_output_format("tensorboard", str(tb_dir)))
    return Logger(folder=str(save_dir), output_formats=formats)


def save_run(
    model: Any,
    venv: Any,
    args: Any,
    algo: str,
    save_dir: Path,
    wall_time: float,
    run: str,
    argv: list[str] | None,
) -> dict[str, Any]:
    """Write model.zip, normalizer.json (if any) and config.json into ``save_dir``.

    config.json records the SHA-256 of every part (``files``) and the padded layout trained on
    (``layout``), which :func:`posc_env.rl.sb3.load_checkpoint` checks; the normalizer is JSON, not
    a pickle (see ``load_checkpoint``'s trust boundary).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from posc_env.rl.sb3 import ObsNormalizer, layout_record, save_checkpoint_part

    norm = ObsNormalizer.from_vecnormalize(venv) if isinstance(venv, VecNormalize) else None
    drop_stale_normalizer(save_dir, norm)
    files = save_checkpoint_part(save_dir, model, norm)
    config = {
        "algo": algo,
        "mode": "shared",
        "run_name": run,
        **provenance(args, algo, argv, int(model.num_timesteps), wall_time),
        "files": files,
        "layout": layout_record(posc_env.parallel_env(**configs.resolve(env_kwargs(args)))),
    }
    (save_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    return config


def drop_stale_normalizer(folder: Path, norm: Any) -> None:
    """Without a normalizer, remove a ``normalizer.json`` an earlier run left in ``folder``
    (``load_checkpoint`` refuses a normalizer that config.json does not expect)."""
    from posc_env.rl.sb3 import NORMALIZER_FILE

    if norm is None:
        (folder / NORMALIZER_FILE).unlink(missing_ok=True)


def provenance(args: Any, algo: str, argv: Any, total: int, wall: float) -> dict[str, Any]:
    """What a checkpoint's config.json records besides its mode: the arguments, the env, the
    command, the commit, the library versions and the wall time."""
    import stable_baselines3
    import torch

    return {
        "args": dataclasses.asdict(args),
        "env": env_kwargs(args),
        "train_disturbances": disturbances(args.disturbance, args.n_envs),
        "vector_env_used": use_vector_env(args) if args.mode == "shared" else False,
        "action_scale": args.action_scale,
        "normalize": bool(args.normalize),
        "command": "python -m train." + algo + (" " + " ".join(argv) if argv else ""),
        "git": git_commit(),
        "versions": {
            "posc_env": posc_env.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
        "total_timesteps": int(total),
        "wall_time_s": round(wall, 2),
        "fps": round(total / max(wall, 1e-9), 1),
    }


def save_dir_of(args: Any, run: str) -> Path:
    """``--save-dir`` if given, else ``<runs_dir>/<run name>`` (never the shipped checkpoints)."""
    return Path(args.save_dir) if args.save_dir else Path(args.runs_dir) / run


#: Where the benchmark (``python -m baselines.compare``) loads its RL checkpoints from.
SHIPPED = Path("checkpoints")


def where_note(algo: str, seed: int, save_dir: Path) -> str:
    """What the run's folder means for the benchmark, to print after training."""
    shipped = SHIPPED / f"{algo}_s{seed}"
    if save_dir.resolve() == shipped.resolve():
        return f"replaced the shipped checkpoint {shipped}, which python -m baselines.compare loads"
    return (
        f"python -m baselines.compare loads {shipped} (not replaced; to replace it: "
        f"--save-dir {shipped})"
    )


def planned_timesteps(requested: int, chunk: int) -> int:
    """The agent-steps SB3 trains for ``requested``: whole chunks (a PPO rollout of ``n_steps``
    per slot, one vector step of all slots for SAC), at least one."""
    return max(1, math.ceil(requested / chunk)) * chunk


#: ``--lr-schedule`` choices: a constant rate, or one falling linearly to 0 over the run.
LR_SCHEDULES = ("constant", "linear")


def learning_rate(args: Any) -> Any:
    """SB3's ``learning_rate`` for ``args``: the float, or ``progress_remaining * rate``."""
    from posc_env.validation import check_choice

    rate = float(args.learning_rate)
    if check_choice(args.lr_schedule, "lr_schedule", LR_SCHEDULES) == "constant":
        return rate
    return lambda progress_remaining: progress_remaining * rate


def plain_learning_rate(model: Any, args: Any) -> None:
    """Put the plain float back as ``model.learning_rate`` before saving, so model.zip holds no
    pickled schedule (``load_checkpoint`` refuses unknown pickled entries; the schedule itself
    is recorded in config.json's args)."""
    model.learning_rate = float(args.learning_rate)


MODES = ("shared", "independent")


def check_mode(mode: str) -> str:
    from posc_env.validation import check_choice

    return check_choice(mode, "mode", MODES)


def train_independent(
    args: Any,
    algo: str,
    make_model: Any,
    save_dir: Path,
    argv: list[str] | None,
    run: str,
    kwargs: dict[str, Any],
    rounds: int = 4,
) -> dict[str, Any]:
    """Independent learners: one model per agent on its :class:`~posc_env.rl.sb3.AgentView`.

    ``rounds`` times over the agents, agent i learns for
    ``total_timesteps / (rounds * N)`` steps while every other agent acts with its own learner
    as it stands (frozen, deterministic, with a frozen copy of its observation statistics).
    The agents start from zero-input partners. Each learner gets its own VecNormalize.
    """
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    from tqdm.auto import tqdm

    from posc_env.rl.sb3 import AgentView, ObsNormalizer, SingleAgentPolicy

    agents = posc_env.parallel_env(**kwargs).possible_agents
    dists = disturbances(args.disturbance, args.n_envs)
    views: dict[str, list[Any]] = {}
    venvs: dict[str, Any] = {}
    models: dict[str, Any] = {}
    for i, a in enumerate(agents):
        views[a] = [
            AgentView(posc_env.parallel_env(disturbance=d, **kwargs), a, args.action_scale)
            for d in dists
        ]
        venv = DummyVecEnv([(lambda v=v: Monitor(v)) for v in views[a]])
        venv.seed(args.seed + 1000 * i)
        if args.normalize:
            venv = VecNormalize(venv, norm_reward=args.norm_reward, clip_obs=10.0, gamma=args.gamma)
        venvs[a] = venv
        sub = save_dir / a
        logger = make_logger(args, sub, Path(args.runs_dir) / run / "tensorboard" / a)
        models[a] = make_model(args, venv, logger)
    chunk = max(1, args.total_timesteps // (rounds * len(agents)))
    t0 = time.perf_counter()
    with tqdm(total=chunk * rounds * len(agents), disable=not args.progress_bar) as bar:
        for _ in range(rounds):
            for a in agents:
                frozen = {
                    b: SingleAgentPolicy(
                        models[b],
                        args.action_scale,
                        ObsNormalizer.from_vecnormalize(venvs[b]) if args.normalize else None,
                    )
                    for b in agents
                    if b != a
                }
                for v in views[a]:
                    v.set_others(frozen)
                models[a].learn(chunk, reset_num_timesteps=False, progress_bar=False)
                bar.update(chunk)
    wall = time.perf_counter() - t0
    from posc_env.rl.sb3 import layout_record, save_checkpoint_part

    total = 0
    files: dict[str, Any] = {}
    for a in agents:
        plain_learning_rate(models[a], args)
        norm = ObsNormalizer.from_vecnormalize(venvs[a]) if args.normalize else None
        drop_stale_normalizer(save_dir / a, norm)
        files.update(save_checkpoint_part(save_dir / a, models[a], norm, prefix=f"{a}/"))
        total += int(models[a].num_timesteps)
    env = posc_env.parallel_env(**kwargs)
    config = {
        "algo": algo,
        "mode": "independent",
        "agents": list(agents),
        "rounds": rounds,
        "run_name": run,
        **provenance(args, algo, argv, total, wall),
        "files": files,
        "layout": {a: layout_record(env, a) for a in agents},
    }
    (save_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    print(f"{algo} independent seed {args.seed}: {total} steps in {wall:.1f} s -> {save_dir}")
    print(where_note(algo, args.seed, save_dir))
    return config


def train(
    args: Any,
    algo: str,
    make_model: Any,
    learn: Any,
    chunk_steps: int,
    argv: list[str] | None,
) -> dict[str, Any]:
    """Check the arguments, build the envs, train, save; returns the checkpoint's config.

    Parameters
    ----------
    args : the script's ``Args``
    algo : str
        ``"ppo"`` or ``"sac"``.
    make_model : callable
        ``(args, venv, logger) -> model``.
    learn : callable
        ``(model, venv) -> None``: the script's call of ``model.learn``.
    chunk_steps : int
        Vector steps SB3 collects between checks of the budget (PPO: ``n_steps``; SAC: 1);
        times the slots, the granularity of ``--total-timesteps``.
    argv : list of str
        The command line, for the provenance.
    """
    check_mode(args.mode)
    key = algo
    if getattr(args, "residual", False):  # the policy's action is the scaled correction
        if args.mode != "shared":
            raise ValidationError("residual: only --mode shared is supported")
        args = dataclasses.replace(args, action_scale=args.residual_scale)
        key = "residual"
    kwargs = resolved_env(args)
    seed_everything(args.seed, args.threads)
    run = run_name(args, algo)
    save_dir = save_dir_of(args, run)
    if args.mode == "independent":
        return train_independent(args, algo, make_model, save_dir, argv, run, kwargs)
    venv = make_vec_env(args, kwargs)
    chunk = chunk_steps * venv.num_envs
    planned = planned_timesteps(args.total_timesteps, chunk)
    if planned != args.total_timesteps:
        what = f"a rollout of {chunk_steps} steps x" if chunk_steps > 1 else "a step of"
        print(
            f"note: {algo} trains in whole chunks ({what} {venv.num_envs} slots = {chunk} "
            f"agent-steps): --total-timesteps {args.total_timesteps} trains {planned} agent-steps"
        )
    logger = make_logger(args, save_dir, Path(args.runs_dir) / run)
    model = make_model(args, venv, logger)
    t0 = time.perf_counter()
    learn(model, venv)
    wall = time.perf_counter() - t0
    config = save_run(model, venv, args, algo, save_dir, wall, run, argv)
    print(
        f"{algo} seed {args.seed}: {config['total_timesteps']} agent-steps in {wall:.1f} s "
        f"({config['fps']:.0f} steps/s) -> {save_dir}"
    )
    print(where_note(key, args.seed, save_dir))
    return config
