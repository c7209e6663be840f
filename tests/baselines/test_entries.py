"""baselines.entries.task_entries: a suite task's RL rows read the checkpoints trained on it."""

from __future__ import annotations

import pathlib

import pytest

pytest.importorskip("stable_baselines3")

from baselines.entries import LEFT_OUT, env_config, rl_entries, task_entries
from baselines.suite import RL_NA, build_policies
from posc_env.envs import configs
from posc_env.errors import ValidationError
from posc_env.evaluation import suite as S
from train import ppo, tasks

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "checkpoints"
TINY = ["--total-timesteps", "64", "--n-steps", "4", "--batch-size", "32", "--n-epochs", "1",
        "--tensorboard", "false", "--progress-bar", "false"]  # fmt: skip


def train_on(task: str, folder: pathlib.Path) -> None:
    """A tiny PPO run on ``task``'s env config (the arguments train.tasks gives)."""
    ppo.main([*tasks.task_arguments(task), "--seed", "0", "--save-dir", str(folder), *TINY])


def test_a_tasks_own_checkpoints_replace_the_bench_ones(tmp_path):
    train_on("paper-output", tmp_path / "paper-output" / "ppo_s0")
    entries = rl_entries(SHIPPED, 1, env_config())
    env = configs.resolve(S.task("paper-output").env)
    mine, where = task_entries(entries, tmp_path, 1, "paper-output", env)
    assert [e.key for e in mine] == [e.key for e in entries]
    assert where["ppo"] == where["ppo_shield"] == str(tmp_path / "paper-output")
    assert where["sac"] == str(tmp_path)  # none of its own: the bench-v0 checkpoints
    built = build_policies(mine, env, "paper-output")
    assert isinstance(built["ppo"], dict) and isinstance(built["ppo_shield"], dict)
    assert built["sac"] == RL_NA  # bench-v0's checkpoint refuses the output layout
    # A task without a folder of its own keeps the entries as they are.
    same, where = task_entries(entries, tmp_path, 1, "paper-d0", env)
    assert same == entries and set(where.values()) == {str(tmp_path)}


def test_a_checkpoint_in_a_tasks_folder_must_be_trained_on_that_task(tmp_path):
    train_on("paper-d0", tmp_path / "paper-output" / "ppo_s0")  # state observations
    env = configs.resolve(S.task("paper-output").env)
    with pytest.raises(ValidationError, match=r"ppo_s0 was trained on env .*'observation': "):
        task_entries(rl_entries(SHIPPED, 1, env_config()), tmp_path, 1, "paper-output", env)


def test_left_out_learners_say_why():
    entries = rl_entries(SHIPPED, 1, env_config())
    env = configs.resolve(S.task("random-32").env)
    built = build_policies(entries, env, "random-32")
    assert built["ppo_ind"] == LEFT_OUT["ppo_ind"]["random-32"]
    assert "32 models" in built["ppo_ind"]
    assert tasks.applies("ppo_ind", "random-128") == LEFT_OUT["ppo_ind"]["random-128"]
    assert tasks.applies("ppo", "random-128") is None
