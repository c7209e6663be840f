"""Train the benchmark's learners on a suite task's own layout (CleanRL-style driver script).

    python -m train.tasks --task paper-output                      # -> runs/tasks/paper-output/
    python -m train.tasks --task random-32 --jobs 2                # two runs side by side
    python -m train.tasks --task random-128 --save-root checkpoints  # replace the shipped ones
    python -m train.tasks --task paper-output --learners ppo,sac --seeds 1

The shipped checkpoints ``checkpoints/<key>_s<seed>`` are trained on ``bench-v0`` (the paper's 8
agents, state observations); three tasks of ``posc-suite-v0`` have another observation layout
(paper-output, random-32 and random-128: output observations, 32 and 128 random agents), where
those networks do not apply. This script trains each learner of
:data:`baselines.entries.LEARNERS` on such a task's env config (``suite-v0/<task>``: its
scenario, observation, disturbance ...) with the learner's own tuned settings, one run per seed,
each by the learner's script (``python -m train.ppo`` ...) as a child process, into
``<save-root>/<task>/<key>_s<seed>``. Every run's config.json records its command, the git
commit and its wall time; the suite (:func:`baselines.entries.task_entries`) loads
``checkpoints/<task>/`` where it exists.

The tuned settings were tuned on the paper's 8 agents. On a scenario of N agents a run keeps
them *per agent-sample* (:func:`scaled_arguments`): SB3's PPO already does (its rollout and
minibatches count agent-steps); SAC's ``--gradient-steps`` grows by N / 8, so that it makes the
same number of updates per agent-sample (2 per vector step of 16 slots on the paper); TorchRL's
MAPPO and IPPO count copies and minibatches in env-steps of all agents, so ``--num-envs`` and
``--minibatch-size`` shrink by 8 / N, keeping each batch at 16,384 agent-steps and each
minibatch at 4,096 (48 batches, 40 updates per batch, as on the paper).

A learner that has no meaning on a task is left out there (:func:`applies`, with the reason):
independent PPO on the random scenarios would be one SB3 model per agent (32 or 128 models in
every step and in the checkpoint).
"""

from __future__ import annotations

import concurrent.futures
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scripts import cli

PROG = "python -m train.tasks"
#: Where the runs go unless ``--save-root`` says otherwise (``runs/`` is not tracked by git).
DEFAULT_ROOT = "runs/tasks"


@dataclass
class Args:
    task: str = "paper-output"
    """the suite task whose env config the learners train on (paper-output, random-32,
    random-128, or any task)"""
    learners: str = "all"
    """comma-separated learner keys of baselines.entries.LEARNERS, or 'all'"""
    seeds: int = 3
    """training seeds 0 .. seeds-1 of every learner"""
    save_root: str = DEFAULT_ROOT
    """runs go to <save-root>/<task>/<key>_s<seed> (checkpoints: replace the shipped ones)"""
    jobs: int = 1
    """runs side by side (each with one torch and one BLAS thread)"""
    skip_existing: bool = False
    """leave a run out when its folder already holds a config.json"""


def applies(key: str, task: str) -> str | None:
    """Why learner ``key`` is left out of ``task`` (:data:`baselines.entries.LEFT_OUT`), or
    None."""
    from baselines.entries import LEFT_OUT

    return LEFT_OUT.get(key, {}).get(task)


def scaled_arguments(script: str, n_agents: int) -> list[str]:
    """The options of ``python -m <script>`` that keep its tuned settings per agent-sample on
    a scenario of ``n_agents`` agents (the tuning's 8; module docstring); none on 8 agents."""
    if n_agents == 8:
        return []
    r = n_agents / 8
    if script == "train.sac":
        from train import sac

        return ["--gradient-steps", str(max(1, round(sac.Args.gradient_steps * r)))]
    if script == "train.mappo":
        from train import mappo

        return [
            "--num-envs", str(max(1, round(mappo.Args.num_envs / r))),
            "--minibatch-size", str(max(1, round(mappo.Args.minibatch_size / r))),
        ]  # fmt: skip
    return []


def task_arguments(task: str) -> list[str]:
    """The training scripts' env options that give the env config of the suite task ``task``
    (the interface is the scripts' own, v0, as every suite task's)."""
    from posc_env.envs import configs
    from posc_env.evaluation import suite as S
    from train.common import BENCH_ENV

    env = configs.get(S.task(task).config)
    if env.get("interface") != BENCH_ENV["interface"]:
        raise cli.ValidationError(
            f"task {task} uses interface {env.get('interface')!r}; the training scripts train "
            f"interface {BENCH_ENV['interface']!r}"
        )
    out = []
    for k, v in env.items():
        if k != "interface":
            out += [cli.flag(k), str(v)]
    return out


def runs(args: Args) -> list[tuple[Any, int, Path]]:
    """(learner, seed, folder) of every run ``args`` ask for, in order."""
    from baselines.entries import LEARNERS

    keys = [learner.key for learner in LEARNERS]
    wanted = keys if args.learners == "all" else [k.strip() for k in args.learners.split(",")]
    unknown = [k for k in wanted if k not in keys]
    if unknown:
        raise cli.ValidationError(
            f"--learners: unknown learner(s) {unknown}; the benchmark has {', '.join(keys)}"
        )
    root = Path(args.save_root) / args.task
    out = []
    for learner in LEARNERS:
        if learner.key not in wanted:
            continue
        why = applies(learner.key, args.task)
        if why:
            print(f"{PROG}: {learner.key} left out of {args.task}: {why}")
            continue
        for s in range(args.seeds):
            folder = root / f"{learner.key}_s{s}"
            if args.skip_existing and (folder / "config.json").is_file():
                continue
            out.append((learner, s, folder))
    return out


def main(argv: list[str] | None = None) -> dict[str, float]:
    from baselines.entries import run_training
    from posc_env.evaluation import suite as S

    argv = sys.argv[1:] if argv is None else argv
    checks = {
        "task": cli.choice(*(t.name for t in S.tasks())),
        "seeds": cli.integer(1, 100),
        "jobs": cli.integer(1, 64),
    }
    args = cli.parse_args(Args, argv, __doc__.split("\n")[0], prog=PROG, checks=checks)
    cli.check_writable(args.save_root, "--save-root")
    extra = task_arguments(args.task)
    import posc_env
    from posc_env.envs import configs

    n_agents = len(posc_env.parallel_env(**configs.resolve(S.task(args.task).env)).possible_agents)
    todo = runs(args)
    repo = Path(__file__).resolve().parents[1]
    walls: dict[str, float] = {}
    with cli.Children() as kids:

        def one(run: tuple[Any, int, Path]) -> tuple[str, float]:
            learner, s, folder = run
            cmd = [*learner.command(s), *extra, *scaled_arguments(learner.script, n_agents)]
            cmd += ["--save-dir", str(folder), "--progress-bar", "false"]
            wall = run_training(kids, cmd, folder, repo, capture=True)
            print(f"{args.task} {learner.key}_s{s}: {wall:.1f} s -> {folder}", flush=True)
            return f"{learner.key}_s{s}", wall

        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            for key, wall in pool.map(one, todo):
                walls[key] = wall
    return walls


if __name__ == "__main__":
    cli.main(main, PROG)
