"""What train.ppo and train.sac share: the benchmark env, argument parsing, seeding, saving.

The RL-friendly benchmark config (:data:`BENCH_ENV`) is the paper's scenario sampled every
``dt = 0.4`` s for ``max_cycles = 250`` steps (100 s): long enough for the reference controller
to settle (its error decays within ~20 s), coarse enough that an episode has few steps for
``gamma = 0.95``. Why 0.4 and not 0.5: the certificates are for the continuous-time loop; held
over a sample, the designed gains (``K1 = -2.10`` on agents 5, 6, 8) give ``1 + dt K1 < 0`` at
dt = 0.5 and the output-feedback loop then drives ``x_8`` to -0.45 in 5 of 20 episodes; at
dt = 0.4 (``1 + dt K1 = 0.16``) and below no reference variant leaves the positive orthant.
``baselines.compare`` evaluates every policy on exactly this config.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import json
import os
import random
import subprocess
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np

import posc_env
from posc_env.errors import ValidationError

#: The env every benchmark policy is trained and evaluated on (disturbance chosen per run).
BENCH_ENV: dict[str, Any] = {
    "scenario": "paper",
    "dt": 0.4,
    "max_cycles": 250,
    "observation": "state",
    "reference": "generator",
    "positivity": "monitor",
}

#: Input magnitude that the policy's action 1.0 stands for. The reference controller's largest
#: input on the benchmark config is 16.4 (output feedback; 14.1 with state feedback); 20 covers
#: it, whereas the env's own bound (1e3) would make almost every action of an untrained policy a
#: kick of hundreds.
ACTION_SCALE = 20.0

REPO = Path(__file__).resolve().parent.parent


# --- command line -------------------------------------------------------------------------------


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string literal after each field, as tyro reads)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean (true/false); found {text!r}")


def parse_args(cls: type, argv: list[str] | None = None, description: str | None = None) -> Any:
    """Parse ``--field-name value`` options into the dataclass ``cls`` (a tyro stand-in).

    Booleans take ``--flag`` (true), ``--flag true`` or ``--flag false``.
    """
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        kind = f.type if isinstance(f.type, type) else eval(f.type)  # our own annotations
        if kind is bool:
            conv: Any = _bool
        elif kind in (int, float, str):
            conv = kind
        else:
            conv = str
        extra: dict[str, Any] = {"nargs": "?", "const": True} if kind is bool else {}
        parser.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=conv,
            default=f.default,
            metavar=kind.__name__.upper() if isinstance(kind, type) else "VALUE",
            help=docs.get(f.name, ""),
            **extra,
        )
    return cls(**vars(parser.parse_args(argv)))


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
    return value == "true" or (value == "auto" and args.n_envs >= VECTOR_FROM)


def make_vec_env(args: Any) -> Any:
    """The parameter-sharing VecEnv of ``args.n_envs`` env copies (8 slots each), normalised."""
    from stable_baselines3.common.vec_env import VecNormalize

    from posc_env.sb3 import SharedPolicyVecEnv

    dists = disturbances(args.disturbance, args.n_envs)
    scale = {"action_scale": args.action_scale, "reward_scale": args.reward_scale}
    if use_vector_env(args):
        from posc_env.vector import sb3_vec_env

        counts = {d: dists.count(d) for d in dict.fromkeys(dists)}
        venv = sb3_vec_env(
            [posc_env.vector_env(n, disturbance=d, **env_kwargs(args)) for d, n in counts.items()],
            **scale,
        )
    else:
        envs = [posc_env.parallel_env(disturbance=d, **env_kwargs(args)) for d in dists]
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
    """CleanRL's run name: scenario, algorithm, seed, time."""
    return f"{args.scenario}__{algo}__{args.exp_name}__{args.seed}__{int(time.time())}"


def make_logger(args: Any, algo: str, save_dir: Path) -> tuple[Any, str]:
    """SB3 logger writing TensorBoard to runs/<run> and progress.csv next to the checkpoint."""
    from stable_baselines3.common.logger import Logger, make_output_format

    name = run_name(args, algo)
    tb = Path(args.runs_dir) / name
    formats = [make_output_format("csv", str(save_dir))]
    if args.tensorboard:
        tb.mkdir(parents=True, exist_ok=True)
        formats.append(make_output_format("tensorboard", str(tb)))
    return Logger(folder=str(save_dir), output_formats=formats), name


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
    """Write model.zip, vecnormalize.pkl (if any) and config.json into ``save_dir``."""
    from stable_baselines3.common.vec_env import VecNormalize

    save_dir.mkdir(parents=True, exist_ok=True)
    model.save(save_dir / "model.zip")
    if isinstance(venv, VecNormalize):
        venv.save(str(save_dir / "vecnormalize.pkl"))
    config = {
        "algo": algo,
        "mode": "shared",
        "run_name": run,
        **provenance(args, algo, argv, int(model.num_timesteps), wall_time),
    }
    (save_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    return config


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


def default_save_dir(args: Any, algo: str) -> Path:
    return Path(args.save_dir) if args.save_dir else Path("checkpoints") / f"{algo}_s{args.seed}"


def quiet_env() -> None:
    """Keep torch/BLAS from spawning threads on the shared CPU."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")


MODES = ("shared", "independent")


def check_mode(mode: str) -> str:
    from posc_env.validation import check_choice

    return check_choice(mode, "mode", MODES)


def train_independent(
    args: Any, algo: str, make_model: Any, save_dir: Path, argv: list[str] | None, rounds: int = 4
) -> dict[str, Any]:
    """Independent learners: one model per agent on its :class:`~posc_env.sb3.AgentView`.

    ``rounds`` times over the agents, agent i learns for
    ``total_timesteps / (rounds * N)`` steps while every other agent acts with its own learner
    as it stands (frozen, deterministic, with a frozen copy of its observation statistics).
    The agents start from zero-input partners. Each learner gets its own VecNormalize.
    """
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    from tqdm.auto import tqdm

    from posc_env.sb3 import AgentView, ObsNormalizer, SingleAgentPolicy

    agents = posc_env.parallel_env(**env_kwargs(args)).possible_agents
    dists = disturbances(args.disturbance, args.n_envs)
    views: dict[str, list[Any]] = {}
    venvs: dict[str, Any] = {}
    models: dict[str, Any] = {}
    for i, a in enumerate(agents):
        views[a] = [
            AgentView(
                posc_env.parallel_env(disturbance=d, **env_kwargs(args)), a, args.action_scale
            )
            for d in dists
        ]
        venv = DummyVecEnv([(lambda v=v: Monitor(v)) for v in views[a]])
        venv.seed(args.seed + 1000 * i)
        if args.normalize:
            venv = VecNormalize(venv, norm_reward=args.norm_reward, clip_obs=10.0, gamma=args.gamma)
        venvs[a] = venv
        sub = save_dir / a
        sub.mkdir(parents=True, exist_ok=True)
        logger, _ = make_logger(args, f"{algo}-{a}", sub)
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
    total = 0
    for a in agents:
        sub = save_dir / a
        models[a].save(sub / "model.zip")
        if args.normalize:
            venvs[a].save(str(sub / "vecnormalize.pkl"))
        total += int(models[a].num_timesteps)
    config = {
        "algo": algo,
        "mode": "independent",
        "agents": list(agents),
        "rounds": rounds,
        "run_name": run_name(args, algo),
        **provenance(args, algo, argv, total, wall),
    }
    (save_dir / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    print(f"{algo} independent seed {args.seed}: {total} steps in {wall:.1f} s -> {save_dir}")
    return config
