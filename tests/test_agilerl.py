"""AgileRL's IPPO on posc_env, through its documented PettingZoo path, agents named by type.

AgileRL shares networks between agents whose names have the same ``<group>_`` prefix and
asserts that they have equal spaces; ``parallel_env(agent_names="type")`` names the agents
``type<k>_<j>``, so each agent type gets one actor and one critic. AgileRL 2.58 pins pettingzoo
1.26.1, so it lives in a virtual environment of its own: the fixture builds
``runs/venv-agilerl`` with ``pip install torch==2.13.0 -e ".[agilerl]"`` (a few minutes where the
wheels are cached; reused while it imports) unless ``POSC_AGILERL_PYTHON`` names a Python that
has the extra. The script follows AgileRL's IPPO example training loop (``AsyncPettingZooVecEnv``
of env factories, ``IPPO(observation_spaces, action_spaces, agent_ids)``, ``get_action``, the
actor's ``scale_action``, ``learn``) for one learning step of two env copies.
"""

from __future__ import annotations

import json

import pytest
from venvs import REPO, run, venv_python

VENV = REPO / "runs" / "venv-agilerl"
PROBE = "import agilerl.algorithms, posc_env"

SCRIPT = r"""
import json
import numpy as np
from agilerl.algorithms import IPPO
from agilerl.vector.pz_async_vec_env import AsyncPettingZooVecEnv
import posc_env

num_envs = 2
env = AsyncPettingZooVecEnv(
    [lambda: posc_env.parallel_env(agent_names="type", dt=0.4, max_cycles=6)] * num_envs
)
obs, info = env.reset(seed=0)
agent = IPPO(
    observation_spaces=[env.single_observation_space(a) for a in env.agents],
    action_spaces=[env.single_action_space(a) for a in env.agents],
    agent_ids=list(env.agents),
    device="cpu",
    batch_size=8,
    learn_step=8,
)
keys = ("states", "actions", "log_probs", "rewards", "dones", "values")
buf = {k: {a: [] for a in agent.agent_ids} for k in keys}
done = {a: np.zeros(num_envs) for a in agent.agent_ids}
steps, in_box = 0, True
for _ in range(-(agent.learn_step // -num_envs)):
    action, log_prob, _, value = agent.get_action(obs=obs, infos=info)
    applied = {}
    for a, act in action.items():
        net = a if a in agent.actors else agent.get_group_id(a)
        space = agent.possible_action_spaces[a]
        if agent.actors[net].squash_output:
            applied[a] = agent.actors[net].scale_action(act)
        else:
            applied[a] = np.clip(act, space.low, space.high)
        in_box &= bool(np.all(np.abs(applied[a]) <= space.high))
    next_obs, reward, term, trunc, info = env.step(applied)
    for a in obs:
        for k, v in zip(keys, (obs, action, log_prob, reward, done, value)):
            buf[k][a].append(v[a])
    done = {a: np.logical_or(term[a], trunc[a]).astype(float) for a in term}
    obs, steps = next_obs, steps + num_envs
loss = agent.learn((*buf.values(), next_obs, done))
env.close()
print(json.dumps({
    "groups": list(agent.shared_agent_ids),
    "agents": list(agent.agent_ids),
    "steps": steps,
    "in_box": in_box,
    "loss": {k: float(v) for k, v in loss.items()},
}))
"""


@pytest.fixture(scope="session")
def agilerl_python():
    """A Python with the agilerl extra (and this checkout) installed."""
    return venv_python(VENV, ["torch==2.13.0", "-e", ".[agilerl]"], PROBE, "POSC_AGILERL_PYTHON")


def test_agilerl_ippo_trains_with_agents_named_by_type(agilerl_python):
    res = run([str(agilerl_python), "-c", SCRIPT], 600, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["groups"] == ["type1", "type2", "type3"]  # one actor and critic per agent type
    assert len(out["agents"]) == 8 and all(a.startswith("type") for a in out["agents"])
    assert out["steps"] == 8 and out["in_box"]
    assert set(out["loss"]) == {"type1", "type2", "type3"}
    assert all(v == v and abs(v) < 1e12 for v in out["loss"].values())  # finite
