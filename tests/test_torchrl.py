"""TorchRL: its PettingZoo wrapper with :func:`posc_env.rl.torchrl.group_map`, and the native
batched env :class:`posc_env.rl.torchrl.PoscTorchRLEnv` against the ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest

import posc_env

pytest.importorskip("torchrl", reason="needs the 'marl' extra")
import torch
from torchrl.envs.libs.pettingzoo import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from posc_env.errors import ValidationError
from posc_env.rl.torchrl import PoscTorchRLEnv, group_map

PAPER_GROUPS = {
    "type1": ["agent_1", "agent_2", "agent_7"],
    "type2": ["agent_3", "agent_4"],
    "type3": ["agent_5", "agent_6", "agent_8"],
}


def test_group_map_is_the_agent_types():
    env = posc_env.parallel_env()
    assert group_map(env) == PAPER_GROUPS
    assert group_map(posc_env.env()) == PAPER_GROUPS  # through the AEC wrappers
    assert group_map(posc_env.vector_env(2)) == PAPER_GROUPS
    for agents in group_map(env).values():  # a group shares its spaces
        assert all(env.observation_space(a) == env.observation_space(agents[0]) for a in agents)
        assert all(env.action_space(a) == env.action_space(agents[0]) for a in agents)


def test_group_map_rejects_other_objects():
    with pytest.raises(ValidationError, match=r"group_map: expected a posc_env env.*found dict"):
        group_map({})


@pytest.mark.parametrize("reference", ["generator", "none"])
def test_pettingzoo_wrapper_with_group_map(reference):
    pz = posc_env.parallel_env(max_cycles=4, reference=reference)
    env = PettingZooWrapper(pz, group_map=group_map(pz))
    check_env_specs(env, seed=0)
    td = env.rollout(10, break_when_any_done=False)
    assert td["type1", "observation"].shape[:2] == (10, 3)
    assert td["type2", "action"].shape == (10, 2, 1)


def test_pettingzoo_wrapper_default_grouping_with_type_names():
    """Names ``type<k>_<j>`` are what TorchRL's default group map parses."""
    pz = posc_env.parallel_env(max_cycles=4, agent_names="type")
    env = PettingZooWrapper(pz)
    assert env.group_map == group_map(pz)
    assert set(env.group_map) == {"type1", "type2", "type3"}
    check_env_specs(env, seed=0)
    env.rollout(6, break_when_any_done=False)


@pytest.mark.parametrize("num_envs", [1, 3])
def test_native_env_passes_check_env_specs(num_envs):
    env = PoscTorchRLEnv(num_envs, max_cycles=3, device="cpu")
    assert env.batch_size == torch.Size([num_envs])
    assert env.group_map == PAPER_GROUPS
    check_env_specs(env, seed=0, break_when_any_done="both")
    td = env.rollout(7, break_when_any_done=False)  # across two automatic resets
    assert td.batch_size == torch.Size([num_envs, 7])
    assert td["type1", "observation"].shape == (num_envs, 7, 3, 8)
    assert td["next", "type3", "reward"].shape == (num_envs, 7, 3, 1)
    assert td["state"].shape == (num_envs, 7, posc_env.parallel_env().state_space.shape[0])
    done = td["next", "done"][0, :, 0].tolist()
    assert done == [False, False, True, False, False, True, False]
    assert env.device == torch.device("cpu")


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"observation": "output", "reference": "none", "disturbance": "none"},
        {"positivity": "terminate"},
        {"backend": "torch"},  # the engine on torch tensors (issue 15)
        {"backend": "torch", "positivity": "terminate", "reference": "none"},
    ],
)
def test_native_env_copy_matches_parallel_env(kwargs):
    """Copy 0, seeded with s, follows ``parallel_env().reset(seed=s)`` step for step, across
    automatic resets, for the same actions."""
    seed, steps, max_cycles = 7, 11, 4
    env = PoscTorchRLEnv(2, max_cycles=max_cycles, **kwargs)
    env.set_seed(seed)
    pz = posc_env.parallel_env(
        max_cycles=max_cycles, **{k: v for k, v in kwargs.items() if k != "backend"}
    )
    obs, _ = pz.reset(seed=seed)
    rng = np.random.default_rng(0)
    td = env.reset()
    for _ in range(steps):
        actions = {a: rng.uniform(-3, 3, pz.action_space(a).shape) for a in pz.agents}
        for g, agents in env.group_map.items():
            a = torch.as_tensor(np.stack([actions[k] for k in agents]), dtype=torch.float32)
            td[g, "action"] = a.expand(2, *a.shape).clone()
        for g, agents in env.group_map.items():
            want = np.stack([obs[k] for k in agents])
            np.testing.assert_allclose(td[g, "observation"][0].numpy(), want, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(td["state"][0].numpy(), pz.state(), rtol=1e-5, atol=1e-5)
        actions = {a: v.astype(np.float32) for a, v in actions.items()}
        obs, rewards, terms, truncs, infos = pz.step(actions)
        td, td_next = env.step_and_maybe_reset(td)
        nxt = td["next"]
        for g, agents in env.group_map.items():
            want = np.stack([obs[k] for k in agents])
            np.testing.assert_allclose(nxt[g, "observation"][0].numpy(), want, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(
                nxt[g, "reward"][0, :, 0].numpy(),
                [rewards[k] for k in agents],
                rtol=1e-5,
                atol=1e-6,
            )
            np.testing.assert_allclose(
                nxt[g, "info", "e"][0].numpy(),
                np.stack([infos[k]["e"] for k in agents]),
                rtol=1e-5,
                atol=1e-5,
            )
        # the global state (MAPPO's critic input), also at the last step of an episode
        np.testing.assert_allclose(nxt["state"][0].numpy(), pz.state(), rtol=1e-5, atol=1e-5)
        assert bool(nxt["terminated"][0]) == any(terms.values())
        assert bool(nxt["truncated"][0]) == any(truncs.values())
        if not pz.agents:
            obs, _ = pz.reset()
        td = td_next


def test_native_env_partial_reset_of_running_copies_is_refused():
    env = PoscTorchRLEnv(3, max_cycles=5)
    td = env.reset()
    td["_reset"] = torch.tensor([[True], [False], [False]])
    with pytest.raises(ValidationError, match=r"reset: copies \[0\] are mid-episode"):
        env.reset(td)


def _wrapped_env():
    """A module-level factory: TorchRL's ParallelEnv pickles it into its worker processes."""
    return PettingZooWrapper(posc_env.parallel_env(max_cycles=5, agent_names="type"))


def test_torchrl_parallel_env_in_subprocesses():
    """TorchRL's ``ParallelEnv`` (worker processes: the env travels pickled) steps two copies
    through episode ends, and starts from the same states as its serial twin with one seed."""
    from torchrl.envs import ParallelEnv, SerialEnv

    par = ParallelEnv(2, _wrapped_env)
    try:
        par.set_seed(3)
        td = par.rollout(8, break_when_any_done=False)
    finally:
        par.close()
    assert td.batch_size == torch.Size([2, 8])
    assert td["type1", "observation"].shape[:3] == (2, 8, 3)
    assert bool(td["next", "done"].any())  # max_cycles 5: an episode ended and reset
    ser = SerialEnv(2, _wrapped_env)
    ser.set_seed(3)
    ser_td = ser.rollout(8, break_when_any_done=False)
    for group in ("type1", "type2", "type3"):
        first, ser_first = td[group, "observation"][:, 0], ser_td[group, "observation"][:, 0]
        torch.testing.assert_close(first, ser_first, rtol=0, atol=0)
        assert not torch.equal(first[0], first[1])  # the copies were seeded apart
