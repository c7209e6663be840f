"""train.tasks: the learners on a suite task's env config, their settings kept per agent-sample."""

from __future__ import annotations

import pytest

from posc_env.errors import ValidationError
from train import mappo, sac, tasks


def test_task_arguments_give_the_tasks_env_config():
    assert tasks.task_arguments("random-32") == [
        "--scenario", "random-32", "--dt", "0.4", "--max-cycles", "250", "--observation",
        "state", "--reference", "generator", "--positivity", "monitor", "--disturbance",
        "abs_sin",
    ]  # fmt: skip


def test_train_tasks_refuses_unknown_learners(tmp_path):
    with pytest.raises(ValidationError, match=r"--learners: unknown learner\(s\) \['nope'\]"):
        tasks.main(["--task", "random-32", "--learners", "ppo,nope", "--save-root", str(tmp_path)])


def test_settings_are_kept_per_agent_sample():
    """On N agents SAC makes N / 8 times the gradient steps per vector step (the same updates
    per agent-sample), MAPPO steps 8 / N times the copies with 8 / N times the minibatch (the
    same agent-steps per batch and per minibatch); PPO counts agent-steps already."""
    assert tasks.scaled_arguments("train.sac", 8) == []
    assert tasks.scaled_arguments("train.sac", 128) == ["--gradient-steps", "32"]
    assert sac.Args.gradient_steps == 2  # per vector step of 16 slots on the paper
    got = tasks.scaled_arguments("train.mappo", 32)
    assert got == ["--num-envs", "8", "--minibatch-size", "128"]
    assert (mappo.Args.num_envs, mappo.Args.minibatch_size) == (32, 512)  # on the paper
    assert tasks.scaled_arguments("train.ppo", 128) == []
