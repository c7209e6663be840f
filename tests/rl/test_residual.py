"""Residual RL (posc_env.rl.residual): reference + scaled correction, behind the shield."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("cvxpy")

import posc_env
from posc_env.envs import configs
from posc_env.errors import ValidationError
from posc_env.policies.reference import ReferencePolicy
from posc_env.rl.residual import (
    ResidualController,
    ResidualEnv,
    ResidualPolicy,
    load_residual,
    reference_design,
)
from posc_env.rl.sb3 import SharedPolicy, load_checkpoint
from train import ppo

ENV = {**configs.get("bench-v0"), "max_cycles": 6}


@pytest.fixture(scope="module")
def design():
    return reference_design(posc_env.parallel_env(**ENV))


def stacked_state(env):
    """The true states (what the shield reads from the state observations)."""
    return np.concatenate([env.unwrapped.agent_state(a) for a in env.possible_agents])


@pytest.mark.slow
def test_step_applies_the_shielded_sum_of_reference_and_correction(design):
    env = ResidualEnv(posc_env.parallel_env(**ENV), design)
    ref = ReferencePolicy(posc_env.parallel_env(**ENV), gains=design, feedback="state")
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for k in range(5):
        corr = {a: rng.normal(0, 3.0, 1) for a in env.agents}
        if k == 2:  # a correction that would drive the states negative: the shield lifts it
            corr = {a: np.array([-500.0]) for a in env.agents}
        x = env.controller.observed_state(obs)
        true = stacked_state(env)
        assert np.all(x <= true) and np.all(true - x <= 2.0**-22 * np.abs(true))
        u_ref = ref(obs)
        want = env.controller.shield.project(
            x[:, None], np.concatenate([u_ref[a] + corr[a] for a in env.agents])[:, None]
        ).u[:, 0]
        obs, _, _, _, infos = env.step(corr)
        got = np.concatenate([infos[a]["applied_action"] for a in env.agents])
        np.testing.assert_array_equal(got, want)
        for a in env.agents:
            np.testing.assert_array_equal(infos[a]["reference_action"], u_ref[a])
        assert stacked_state(env).min() >= 0.0
        if k == 2:
            assert not np.allclose(got, np.concatenate([u_ref[a] + corr[a] for a in env.agents]))


def test_zero_correction_is_the_reference(design):
    env = posc_env.parallel_env(**ENV)
    zero = ResidualPolicy(_Fixed(0.0), ResidualController(env, design))
    ref = ReferencePolicy(env, gains=design, feedback="state")
    a = posc_env.rollout(env, zero, seed=3)
    b = posc_env.rollout(env, ref, seed=3)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)


class _Fixed:
    def __init__(self, value):
        self.value = value

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return {a: np.array([self.value]) for a in observation}, None


def train(tmp_path, *extra):
    argv = [
        "--residual", "--seed", "2", "--max-cycles", "6", "--total-timesteps", "64",
        "--n-steps", "4", "--batch-size", "32", "--n-epochs", "1", "--tensorboard", "false",
        "--progress-bar", "false", "--save-dir", str(tmp_path / "res"),
        "--runs-dir", str(tmp_path / "runs"), *extra,
    ]  # fmt: skip
    return ppo.main(argv), tmp_path / "res"


@pytest.mark.slow
def test_checkpoint_round_trip_is_reference_plus_scaled_correction(tmp_path, design):
    cfg, folder = train(tmp_path, "--residual-scale", "1.5")
    assert cfg["args"]["residual"] and cfg["action_scale"] == 1.5
    env = posc_env.parallel_env(**ENV)
    pol = load_residual(folder, env)
    assert isinstance(pol.residual, SharedPolicy) and pol.residual.action_scale == 1.5
    obs, _ = env.reset(seed=4)
    corr, _ = pol.residual.predict(obs, deterministic=True)
    assert max(float(np.abs(c).max()) for c in corr.values()) <= 1.5
    u_ref = ReferencePolicy(env, gains=design, feedback="state")(obs)
    want = pol.controller.shield.project(
        pol.controller.observed_state(obs)[:, None],
        np.concatenate([u_ref[a] + corr[a] for a in env.agents])[:, None],
    ).u[:, 0]
    got, _ = pol.predict(obs, deterministic=True)
    np.testing.assert_allclose(np.concatenate([got[a] for a in env.agents]), want, atol=1e-12)
    r1 = posc_env.rollout(env, pol, seed=5)
    r2 = posc_env.rollout(env, load_residual(folder), seed=5)  # built on its own env
    np.testing.assert_array_equal(r1.u, r2.u)
    assert r1.x.min() >= 0.0


@pytest.mark.slow
def test_errors(tmp_path):
    _, folder = train(tmp_path)
    plain = tmp_path / "plain"
    plain.mkdir()
    saved = json.loads((folder / "config.json").read_text())
    saved["args"]["residual"] = False
    for f in folder.iterdir():
        (plain / f.name).write_bytes(f.read_bytes())
    (plain / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValidationError, match="not a residual checkpoint"):
        load_residual(plain, posc_env.parallel_env(**ENV))
    # The generic loader would give the correction alone: it refuses and names the right one.
    with pytest.raises(
        ValidationError,
        match=r"config\.json: a residual checkpoint \(train\.ppo --residual\): .* load it "
        r"with posc_env\.rl\.residual\.load_residual",
    ):
        load_checkpoint(folder, posc_env.parallel_env(**ENV))
    with pytest.raises(ValidationError, match="only --mode shared"):
        train(tmp_path, "--mode", "independent")
    with pytest.raises(ValidationError, match="--vector-env true is not supported"):
        train(tmp_path, "--vector-env", "true")


OUTPUT_ENV = {**ENV, "observation": "output", "max_cycles": 40}


def test_output_residual_is_the_output_reference_plus_a_one_sided_correction():
    """Output observations: the output-feedback design, and a correction that only adds input,
    up to the box; a negative correction is the reference itself."""
    env = posc_env.parallel_env(**OUTPUT_ENV)
    ctl = ResidualController(env)
    assert ctl.feedback == "output"
    ref = ReferencePolicy(env, gains=reference_design(env), feedback="output")
    obs, _ = env.reset(seed=3)
    u_ref = ref(obs)

    def first(value):  # the reference is stateful: each call from a fresh start
        ctl.reset()
        return ctl(obs, {a: np.array([value]) for a in env.agents})

    down, up, huge = first(-5.0), first(2.5), first(1e6)
    for a in env.agents:
        np.testing.assert_array_equal(down[a], u_ref[a])
        np.testing.assert_array_equal(up[a], u_ref[a] + 2.5)
        np.testing.assert_array_equal(huge[a], np.maximum(u_ref[a], env.action_bound))


def test_output_residual_keeps_every_state_nonnegative_without_reading_it():
    """Random upward corrections from a start the float32 observations cannot hold exactly:
    the certificate and Gamma >= 0 keep x >= 0 at every step, and the policy never saw x."""
    env = ResidualEnv(posc_env.parallel_env(**OUTPUT_ENV))
    rng = np.random.default_rng(7)
    env.reset(seed=5)  # for the state sizes
    start = {a: rng.uniform(0.1, 3.0, len(env.unwrapped.agent_state(a))) / 3.0
             for a in env.possible_agents}  # fmt: skip
    start[env.possible_agents[0]][0] = 0.0  # a component on the boundary
    env.reset(seed=5, options={"x0": start})
    lowest = np.inf
    while env.agents:
        corr = {a: rng.uniform(-3.0, 6.0, 1) for a in env.agents}
        _, _, _, _, infos = env.step(corr)
        lowest = min(lowest, stacked_state(env).min())
        for a in env.agents:
            assert np.all(infos[a]["applied_action"] >= infos[a]["reference_action"])
    assert lowest >= 0.0


def test_output_residual_policy_restarts_its_observer_every_episode():
    """Episode after episode, a zero correction is the output reference (whose observer
    starts at 0 each episode); a policy that kept the last episode's observer state drifted
    from it and drove states negative."""
    env = posc_env.parallel_env(**OUTPUT_ENV)
    zero = ResidualPolicy(_Fixed(0.0), ResidualController(env))
    ref = ReferencePolicy(env, gains=reference_design(env), feedback="output")
    for seed in (3, 4, 5):
        a = posc_env.rollout(env, zero, seed=seed)
        b = posc_env.rollout(env, ref, seed=seed)
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
        assert a.x.min() >= 0.0
