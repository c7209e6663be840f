"""``python -m train.rllib`` trains across a real two-node Ray cluster on the loopback address.

``ray[rllib]`` pins an older gymnasium, so it lives in a virtual environment of its own: the
fixture builds ``runs/venv-rllib`` with ``pip install torch==2.13.0 -e ".[rllib]"`` (about a
minute where the wheels are cached; reused while it imports) unless ``POSC_RLLIB_PYTHON`` names
a Python that has the extra. The test starts a head node and a second node process with
``ray start`` (one CPU each, so the two env runners land on different nodes), trains one tiny
iteration through ``--address``, and stops both nodes in a ``finally``, leaving no ``raylet``
or ``gcs_server`` behind. Every command has a timeout.
"""

from __future__ import annotations

import json
import os
import secrets
import socket
from pathlib import Path

import pytest
from venvs import REPO, venv_python
from venvs import run as _run

VENV = REPO / "runs" / "venv-rllib"
PROBE = "import ray, ray.rllib, stable_baselines3, posc_env.rl.rllib"


@pytest.fixture(scope="session")
def rllib_python() -> Path:
    """A Python with the rllib extra (and this checkout) installed."""
    return venv_python(VENV, ["torch==2.13.0", "-e", ".[rllib]"], PROBE, "POSC_RLLIB_PYTHON")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_daemons() -> list[str]:
    """The raylet and gcs_server processes on this machine."""
    ps = _run(["ps", "-eo", "pid,args"], 30).stdout.splitlines()
    return [line for line in ps if "/raylet" in line or "/gcs_server" in line]


def test_train_rllib_on_a_two_node_cluster(rllib_python, tmp_path):
    bindir = rllib_python.parent
    ray = str(bindir / "ray")
    port = _free_port()
    address = f"127.0.0.1:{port}"
    env = {
        **os.environ,
        "RAY_USAGE_STATS_ENABLED": "0",
        "PYTHONPATH": str(REPO),
        "OMP_NUM_THREADS": "1",
        # Ray >= 2.52 authenticates with a shared token when RAY_AUTH_MODE=token, and newer
        # releases may require it ("Token authentication is enabled but no authentication token
        # was found"): one fresh token for every node and the driver, as the README says.
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": secrets.token_hex(32),
    }
    node = ["--num-cpus=1", "--object-store-memory=100000000", "--disable-usage-stats"]
    save = tmp_path / "run"
    try:
        head = _run(
            [ray, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
             "--include-dashboard=false", *node],
            180, env=env, cwd=REPO,
        )  # fmt: skip
        assert head.returncode == 0, head.stderr[-2000:]
        second = _run(
            [ray, "start", f"--address={address}", "--node-ip-address=127.0.0.1", *node],
            180, env=env, cwd=REPO,
        )  # fmt: skip
        assert second.returncode == 0, second.stderr[-2000:]
        train = _run(
            [str(rllib_python), "-m", "train.rllib", "--address", address,
             "--num-env-runners", "2", "--iterations", "1", "--max-cycles", "16",
             "--train-batch-size", "64", "--rollout-fragment-length", "32",
             "--minibatch-size", "64", "--num-epochs", "1", "--net-width", "16",
             "--runs-dir", str(tmp_path / "tb"), "--save-dir", str(save)],
            600, env=env, cwd=REPO,
        )  # fmt: skip
        assert train.returncode == 0, (train.stdout + train.stderr)[-4000:]
    finally:
        stop = _run([ray, "stop", "--force"], 180, env=env)
    assert stop.returncode == 0, stop.stderr[-2000:]
    assert _ray_daemons() == []
    config = json.loads((save / "config.json").read_text())
    assert config["cluster"] == {"address": address, "nodes": 2}
    assert len(config["env_runner_nodes"]) == 2
    assert len(set(config["env_runner_nodes"])) == 2  # one env runner on each node
    assert config["env_steps"] >= 64
    assert config["agent_steps"] == 8 * config["env_steps"]
    assert (save / "checkpoint").is_dir()
    assert (save / "progress.csv").read_text().count("\n") == 2  # header and one iteration
    assert list((tmp_path / "tb").rglob("events.out.tfevents.*"))
