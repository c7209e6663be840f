"""Hostile checkpoint folders: crafted copies of the shipped checkpoints that try to run code,
leave their folder, exhaust memory or slip another scenario in; and saves that meet a full disk.

Every case copies a shipped checkpoint to ``tmp_path`` and tampers with it; when the tampered
file carries a SHA-256 record in config.json, the record is rewritten too (an attacker can
rewrite config.json), so each check is reached on its own. The bombs are loaded in a child
process under an address-space limit (``resource.setrlimit(RLIMIT_AS)``) far below what they
inflate to: a loader that read them would die of MemoryError there.
"""

from __future__ import annotations

import base64
import errno
import io
import json
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torchrl")

import posc_env
from posc_env.errors import InputTypeError, ValidationError
from posc_env.rl import checkpoint, marl, sb3
from posc_env.rl.residual import load_residual

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "checkpoints"
MiB = 1 << 20


# --- helpers ---------------------------------------------------------------------------------


def _copy(name: str, dest: Path) -> Path:
    shutil.copytree(SHIPPED / name, dest)
    return dest


def _config(ck: Path) -> dict:
    return json.loads((ck / "config.json").read_text())


def _write_config(ck: Path, cfg: dict) -> None:
    (ck / "config.json").write_text(json.dumps(cfg, indent=2))


def _rehash(ck: Path, rel: str) -> None:
    cfg = _config(ck)
    cfg["files"][rel]["sha256"] = sb3.file_sha256(ck / rel)
    _write_config(ck, cfg)


def _members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def _write_zip(path: Path, items: dict[str, bytes] | list[tuple[str, bytes]]) -> None:
    pairs = items.items() if isinstance(items, dict) else items
    with zipfile.ZipFile(path, "w") as z:
        for n, b in pairs:
            z.writestr(n, b)


def _edit_data(ck: Path, edit, rel: str = "model.zip") -> None:
    """Rewrite the ``data`` JSON of ``ck/rel`` with ``edit(data)`` and re-record its hash."""
    data = json.loads(_members(ck / rel)["data"])
    edit(data)
    _set_member(ck, "data", json.dumps(data).encode(), rel)


def _set_member(ck: Path, name: str, raw: bytes, rel: str = "model.zip") -> None:
    """Replace member ``name`` of ``ck/rel`` by ``raw`` and re-record the file's hash."""
    items = _members(ck / rel)
    items[name] = raw
    _write_zip(ck / rel, items)
    _rehash(ck, rel)


@pytest.fixture
def ppo(tmp_path):
    return _copy("ppo_s0", tmp_path / "ppo")


@pytest.fixture
def sac(tmp_path):
    return _copy("sac_s0", tmp_path / "sac")


@pytest.fixture
def mappo(tmp_path):
    return _copy("mappo_s0", tmp_path / "mappo")


@pytest.fixture
def marker(tmp_path, monkeypatch):
    """A module ``posc_marker`` on sys.path that writes ``marker.txt`` when imported; returns
    the marker file's path. Any loader that imports it by a name from a file is caught."""
    pkg = tmp_path / "importable"
    pkg.mkdir()
    flag = tmp_path / "marker.txt"
    (pkg / "posc_marker.py").write_text(
        f"from pathlib import Path\nPath({str(flag)!r}).write_text('imported')\n"
        "class Env:\n    pass\n"
    )
    monkeypatch.syspath_prepend(str(pkg))
    sys.modules.pop("posc_marker", None)
    yield flag
    sys.modules.pop("posc_marker", None)


# --- nothing named by a checkpoint runs -------------------------------------------------------


@pytest.mark.parametrize("value", ["posc_marker:Env", "posc_marker:Env-v0", "CartPole-v1"])
def test_an_env_in_model_data_is_refused_and_never_imported(ppo, marker, value):
    _edit_data(ppo, lambda d: d.__setitem__("env", value))
    with pytest.raises(ValidationError, match=r"'data' holds key\(s\) \['env'\] that an SB3 ppo"):
        sb3.load_checkpoint(ppo)
    assert not marker.exists() and "posc_marker" not in sys.modules


def test_a_policy_class_naming_another_module_is_refused_and_never_imported(ppo, marker):
    def edit(d):
        d["policy_class"]["__module__"] = "posc_marker"

    _edit_data(ppo, edit)
    with pytest.raises(ValidationError, match=r"the policy class is not .*ActorCriticPolicy"):
        sb3.load_checkpoint(ppo)
    assert not marker.exists()


def test_pickled_entries_of_known_keys_are_never_unpickled(ppo, marker):
    """A payload that imports the marker module in the spaces' cloudpickle blob: the loader
    reads only the plain ``_shape`` beside it, so the checkpoint loads and nothing runs."""
    payload = base64.b64encode(b"cposc_marker\nEnv\n(tR.").decode()

    def edit(d):
        for key in ("observation_space", "action_space", "lr_schedule", "policy_class"):
            d[key][":serialized:"] = payload

    _edit_data(ppo, edit)
    pol = sb3.load_checkpoint(ppo)
    assert pol.model.observation_space.shape == (16,)
    assert not marker.exists() and "posc_marker" not in sys.modules


def test_a_pickle_in_policy_pth_is_refused_by_the_weights_only_loader(ppo, tmp_path):
    import torch

    flag = tmp_path / "opened.txt"

    class Evil:
        def __reduce__(self):
            return (open, (str(flag), "w"))

    buf = io.BytesIO()
    torch.save({"evil": Evil()}, buf)
    _set_member(ppo, "policy.pth", buf.getvalue())
    with pytest.raises(ValidationError, match=r"policy\.pth is not a tensor file torch's weights"):
        sb3.load_checkpoint(ppo)
    assert not flag.exists()


def test_a_py_file_beside_the_model_is_never_imported(tmp_path, monkeypatch):
    """From the folder that holds the checkpoint (the repository root for baselines.compare),
    ``ck.notes`` is importable as a namespace package; no loader imports it, whatever the files
    name, and none touches sys.path."""
    ck = _copy("ppo_s0", tmp_path / "ck")
    flag = tmp_path / "notes-ran.txt"
    (ck / "notes.py").write_text(f"open({str(flag)!r}, 'w').write('ran')\nclass Env: pass\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    path_before = list(sys.path)
    assert sb3.load_checkpoint("ck") is not None  # loads with the file beside it
    for value in ("ck.notes:Env", "notes:Env"):
        _edit_data(ck, lambda d, v=value: d.__setitem__("env", v))
        with pytest.raises(ValidationError, match=r"holds key\(s\) \['env'\]"):
            sb3.load_checkpoint("ck")

    def edit(d):
        d["policy_class"]["__module__"] = "ck.notes"

    _edit_data(ck, edit)
    with pytest.raises(ValidationError, match=r"the policy class is not"):
        sb3.load_checkpoint("ck")
    assert not flag.exists()
    assert sys.path == path_before
    assert not [m for m in sys.modules if m == "ck" or m.startswith(("ck.", "notes"))]


# --- archive members ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["../evil.py", "/etc/cron.d/x", "sub/../../x", "evil.pth"])
def test_unexpected_model_members_are_refused(ppo, name):
    items = [*_members(ppo / "model.zip").items(), (name, b"print('x')")]
    _write_zip(ppo / "model.zip", items)
    _rehash(ppo, "model.zip")
    with pytest.raises(ValidationError, match=r"model\.zip: unexpected member\(s\) '"):
        sb3.load_checkpoint(ppo)
    assert not (ppo.parent / "evil.py").exists()


def test_a_member_twice_is_refused(ppo):
    items = list(_members(ppo / "model.zip").items())
    with pytest.warns(UserWarning, match="Duplicate name"):
        _write_zip(ppo / "model.zip", [*items, ("data", items[0][1])])
    _rehash(ppo, "model.zip")
    with pytest.raises(ValidationError, match=r"member\(s\) \['data'\] appear more than once"):
        sb3.load_checkpoint(ppo)


def test_compressed_records_inside_policy_pth_are_refused(ppo):
    """torch stores its records; a deflated one could inflate past what was read (a nested
    bomb), so it is refused before torch opens the file."""
    with zipfile.ZipFile(io.BytesIO(_members(ppo / "model.zip")["policy.pth"])) as inner:
        records = {n: inner.read(n) for n in inner.namelist()}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as inner:
        for n, b in records.items():
            inner.writestr(n, b)
    _set_member(ppo, "policy.pth", buf.getvalue())
    with pytest.raises(ValidationError, match=r"policy\.pth holds compressed records \['archive"):
        sb3.load_checkpoint(ppo)


def test_tensors_of_another_shape_are_refused(ppo):
    import torch

    raw = _members(ppo / "model.zip")["policy.pth"]
    state = torch.load(io.BytesIO(raw), weights_only=True)
    key = next(iter(state))
    state[key] = torch.zeros(3, 3)
    buf = io.BytesIO()
    torch.save(state, buf)
    _set_member(ppo, "policy.pth", buf.getvalue())
    with pytest.raises(ValidationError, match=rf"policy\.pth entry '{key}' is \(\(3, 3\)"):
        sb3.load_checkpoint(ppo)


@pytest.mark.parametrize("name", ["../x.npy", "/abs.npy", "evil.txt"])
def test_unexpected_npz_members_are_refused(mappo, name):
    items = list(_members(mappo / "weights.npz").items())
    buf = io.BytesIO()
    np.save(buf, np.zeros(2))
    _write_zip(mappo / "weights.npz", [*items, (name, buf.getvalue())])
    _rehash(mappo, "weights.npz")
    match = r"is not an \.npy array" if not name.endswith(".npy") else r"unexpected \['"
    with pytest.raises(ValidationError, match=match):
        marl.load_checkpoint(mappo)


def test_an_npz_header_claiming_a_huge_array_is_refused_before_reading(mappo):
    """The header of an expected member claims 2^40 entries: refused from the header alone
    (numpy would allocate the array first)."""
    name = next(n for n in _members(mappo / "weights.npz") if n.endswith("weight.npy"))
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f4", "fortran_order": False, "shape": (1 << 40,)}
    )
    _set_member(mappo, name, header.getvalue(), "weights.npz")
    with pytest.raises(ValidationError, match=rf"tensor '{name[:-4]}' has shape \(1099511627776,"):
        marl.load_checkpoint(mappo)


# --- bombs, under a memory limit ------------------------------------------------------------


def _deflate_bomb(path: Path, items: dict[str, bytes], name: str, size: int, head: bytes) -> None:
    """A zip of ``items`` plus ``name``: ``head`` followed by zeros up to ``size`` bytes,
    deflated (about 1000 times smaller)."""
    with zipfile.ZipFile(path, "w") as z:
        for n, b in items.items():
            if n != name:
                z.writestr(n, b)
        info = zipfile.ZipInfo(name)
        info.compress_type = zipfile.ZIP_DEFLATED
        with z.open(info, "w", force_zip64=True) as f:
            f.write(head)
            zeros, left = bytes(MiB), size - len(head)
            while left > 0:
                f.write(zeros[: min(MiB, left)])
                left -= MiB


BOMB = 384 * MiB  # what each bomb inflates to
HEADROOM = 128 * MiB  # the child's address space beyond what a clean load needs

CHILD = textwrap.dedent(
    """
    import json, os, resource, sys, warnings
    warnings.simplefilter("ignore")
    from posc_env.rl import marl, sb3

    def vm():
        for line in open("/proc/self/status"):
            if line.startswith("VmPeak:"):
                return int(line.split()[1]) * 1024

    folders = json.loads(sys.argv[1])
    sb3.load_checkpoint(folders["clean_ppo"]); marl.load_checkpoint(folders["clean_mappo"])
    limit = vm() + int(sys.argv[2])
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    out = {}
    for key, folder in folders.items():
        load = marl.load_checkpoint if "mappo" in key else sb3.load_checkpoint
        try:
            load(folder)
            out[key] = "loaded"
        except MemoryError:
            out[key] = "MemoryError"
        except Exception as exc:
            out[key] = f"{type(exc).__name__}: {exc}"
    print(json.dumps(out))
    """
)


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
def test_zip_and_npz_bombs_are_refused_under_a_memory_limit(tmp_path):
    folders = {
        "clean_ppo": _copy("ppo_s0", tmp_path / "clean_ppo"),
        "clean_mappo": _copy("mappo_s0", tmp_path / "clean_mappo"),
    }
    ppo_items = _members(SHIPPED / "ppo_s0" / "model.zip")
    for member, head in (("data", ppo_items["data"][:-1] + b" "), ("policy.pth", b"PK")):
        ck = _copy("ppo_s0", tmp_path / f"bomb_{member}")
        _deflate_bomb(ck / "model.zip", ppo_items, member, BOMB, head)
        _rehash(ck, "model.zip")
        folders[f"bomb_{member}"] = ck
    npz = _members(SHIPPED / "mappo_s0" / "weights.npz")
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": "<f4", "fortran_order": False, "shape": (BOMB // 4,)}
    )
    ck = _copy("mappo_s0", tmp_path / "bomb_mappo")
    _deflate_bomb(ck / "weights.npz", npz, "evil.npy", BOMB, header.getvalue())
    _rehash(ck, "weights.npz")
    folders["bomb_mappo"] = ck
    assert all((f / n).stat().st_size < 8 * MiB for f in folders.values() for n in f.iterdir())
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps({k: str(v) for k, v in folders.items()}),
         str(HEADROOM)],
        capture_output=True, text=True, cwd=ROOT, env=env, check=False, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["clean_ppo"] == out["clean_mappo"] == "loaded"
    assert out["bomb_data"].startswith("ValidationError: ")
    assert "member 'data' inflates to more than 1048576 bytes" in out["bomb_data"]
    assert "member 'policy.pth' inflates to more than" in out["bomb_policy.pth"]
    missing = "tensors do not match the networks: missing [], unexpected ['evil']"
    assert missing in out["bomb_mappo"]


def test_a_model_zip_past_its_size_limit_is_refused_unread(ppo, monkeypatch):
    monkeypatch.setattr(sb3, "MAX_ARCHIVE_BYTES", 1000)
    with pytest.raises(ValidationError, match=r"model\.zip: \d+ bytes, more than the 1000 bytes"):
        sb3.load_checkpoint(ppo)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
@pytest.mark.parametrize("name", ["model.zip", "config.json"])
def test_a_fifo_as_a_checkpoint_file_is_refused_without_blocking(ppo, name):
    (ppo / name).unlink()
    os.mkfifo(ppo / name)
    match = r"model\.zip: not a regular file" if name == "model.zip" else "not found"
    with pytest.raises(ValidationError, match=match):
        sb3.load_checkpoint(ppo)


# --- network sizes ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("arch", "match"),
    [
        ({"pi": [20000, 20000], "vf": [64]}, r"net_arch\.pi: a layer width = 20000 is outside"),
        ([64] * 17, r"net_arch has 17 hidden layers, more than MAX_DEPTH = 16"),
        ({"pi": [4096, 4096], "vf": [4096, 4096]}, r"would have \d+ parameters, more than the"),
        ({"pi": [True]}, r"a layer width must be an integer; found True"),
        ({"pi": [0]}, r"a layer width = 0 is outside \[1, 4096\]"),
        ({"pi": [64], "qf": [64]}, r"net_arch: unknown key\(s\) \['qf'\]"),
        ("tiny", r"net_arch must be a list of widths or a mapping"),
    ],
)
def test_oversize_or_malformed_networks_are_refused_before_building(ppo, monkeypatch, arch, match):
    from stable_baselines3.common.policies import ActorCriticPolicy

    def never(*args, **kwargs):
        raise AssertionError("a network was built")

    monkeypatch.setattr(ActorCriticPolicy, "__init__", never)
    _edit_data(ppo, lambda d: d["policy_kwargs"].__setitem__("net_arch", arch))
    with pytest.raises(ValidationError, match=match):
        sb3.load_checkpoint(ppo)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("activation_fn", {":type:": "x", ":serialized:": "gAU="}, r"\['activation_fn'\] are not"),
        ("log_std_init", 1e9, r"log_std_init must be a number in \[-100, 100\]"),
        ("ortho_init", "yes", r"ortho_init must be true or false"),
    ],
)
def test_unknown_or_bad_policy_kwargs_are_refused(ppo, key, value, match):
    _edit_data(ppo, lambda d: d["policy_kwargs"].__setitem__(key, value))
    with pytest.raises(ValidationError, match=match):
        sb3.load_checkpoint(ppo)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("seed", -1, r"data: seed = -1 is outside \[0, 4294967295\]"),
        ("num_timesteps", "many", r"num_timesteps must be an integer; found 'many'"),
        ("use_sde", 1, r"use_sde must be true or false; found 1"),
    ],
)
def test_bad_data_values_are_refused(ppo, key, value, match):
    _edit_data(ppo, lambda d: d.__setitem__(key, value))
    with pytest.raises(ValidationError, match=match):
        sb3.load_checkpoint(ppo)


def test_a_sac_network_too_large_is_refused(sac):
    _edit_data(sac, lambda d: d["policy_kwargs"].__setitem__("net_arch", [4000, 4000]))
    with pytest.raises(ValidationError, match=r"would have \d+ parameters, more than the 16777216"):
        sb3.load_checkpoint(sac)


@pytest.mark.parametrize(
    ("width", "match"),
    [
        (8000, r"net_width = 8000 is outside \[1, 4096\]"),
        (2000, r"the networks would have \d+ parameters, more than the 16777216"),
        (True, r"net_width must be an integer; found True"),
        (64.5, r"net_width must be an integer; found 64.5"),
    ],
)
def test_marl_network_width_is_bounded_before_building(mappo, monkeypatch, width, match):
    def never(*args, **kwargs):
        raise AssertionError("a network was built")

    monkeypatch.setattr(marl, "make_networks", never)
    cfg = _config(mappo)
    cfg["net_width"] = width
    _write_config(mappo, cfg)
    with pytest.raises(ValidationError, match=match):
        marl.load_checkpoint(mappo)


# --- names and folders ----------------------------------------------------------------------


@pytest.mark.parametrize("name", ["..", "../x", "/abs/dir", "a/b", ".hidden", "nul\x00", ""])
def test_agent_names_that_are_no_names_never_become_paths(tmp_path, name):
    with pytest.raises(ValidationError, match=r"ck: agent name '.*' is not a valid name"):
        checkpoint.agent_folder(tmp_path, name, "ck")


def test_an_independent_checkpoint_refuses_agent_names_that_leave_it(tmp_path):
    """An env whose agents are named ``../agent_k`` (as a scenario with such names would
    give): the loader refuses them before it reads anything of ``../agent_k``."""
    ck = _copy("ppo_ind_s0", tmp_path / "ind")
    _copy("ppo_ind_s0", tmp_path / "outside")  # what a '..' name would read
    env = posc_env.parallel_env(dt=0.4, max_cycles=250, interface="v0")
    env.possible_agents = [f"../outside/{a}" for a in env.possible_agents]
    cfg = _config(ck)
    cfg["layout"] = {f"../outside/{a}": v for a, v in cfg["layout"].items()}
    _write_config(ck, cfg)
    with pytest.raises(ValidationError, match=r"agent name '\.\./outside/agent_1' is not a valid"):
        sb3.load_checkpoint(ck, env)


@pytest.mark.parametrize("part", ["agent_1", "agent_1/model.zip"])
def test_symbolic_links_out_of_the_checkpoint_are_refused(tmp_path, part):
    ck = _copy("ppo_ind_s0", tmp_path / "ind")
    other = _copy("ppo_ind_s0", tmp_path / "other")
    target = ck / part
    shutil.rmtree(target) if target.is_dir() else target.unlink()
    target.symlink_to(other / part)
    with pytest.raises(ValidationError, match=r"leaves its folder"):
        sb3.load_checkpoint(ck)


def test_save_checkpoint_part_refuses_a_prefix_that_is_no_name(tmp_path):
    """A part named '..' would write and delete in the parent of the checkpoint: refused
    before anything is written or removed."""
    from stable_baselines3 import PPO

    root = tmp_path / "run" / "save"
    root.mkdir(parents=True)
    (tmp_path / "run" / "normalizer.json").write_text("{}")  # someone else's file
    model = PPO("MlpPolicy", "Pendulum-v1", n_steps=8, batch_size=8, device="cpu")
    with pytest.raises(ValidationError, match=r"agent name '\.\.' is not a valid name"):
        sb3.save_checkpoint_part(root / "..", model, None, prefix="../")
    assert (tmp_path / "run" / "normalizer.json").read_text() == "{}"
    assert not (tmp_path / "run" / "model.zip").exists()
    with pytest.raises(ValidationError, match=r"prefix 'agent_2/' is not the folder's name"):
        sb3.save_checkpoint_part(root / "agent_1", model, None, prefix="agent_2/")


# --- the scenario is pinned by content ------------------------------------------------------


def _scenario_file(path: Path, edit=None) -> Path:
    from posc_env.scenarios import from_dict, paper, to_dict
    from posc_env.scenarios import io as sio

    spec = to_dict(paper())
    if edit is not None:
        edit(spec)
    return sio.save(from_dict(spec), path)


def _point_to_file(ck: Path, name: str = "scenario.json") -> None:
    cfg = _config(ck)
    cfg["env"]["scenario"] = name  # relative to the working directory, as training records it
    _write_config(ck, cfg)


def _other_dynamics(spec):
    spec["generator_gain"] = 2.5
    spec["agents"][2]["A"][0][0] = -2.5


def test_a_scenario_file_with_other_dynamics_is_refused_naming_the_difference(
    ppo, tmp_path, monkeypatch
):
    _point_to_file(ppo)
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    _scenario_file(here / "scenario.json")
    _scenario_file(there / "scenario.json", _other_dynamics)
    monkeypatch.chdir(here)
    assert sb3.load_checkpoint(ppo) is not None  # the recorded content: loads
    monkeypatch.chdir(there)
    with pytest.raises(
        ValidationError,
        match=r"config\.json: the scenario 'scenario\.json' \(resolved from .*there\) is not the "
        r"one the checkpoint was trained on: generator_gain differs; agents\[2\] \('agent_3'\): "
        r"A differ; run from the folder",
    ):
        sb3.load_checkpoint(ppo)
    with pytest.raises(ValidationError, match=r"generator_gain differs; agents\[2\]"):
        load_residual(_point_and_return(tmp_path, "residual_s0"))


def _point_and_return(tmp_path: Path, name: str) -> Path:
    ck = _copy(name, tmp_path / f"{name}_copy")
    _point_to_file(ck)
    return ck


def test_a_marl_checkpoint_on_another_scenario_is_refused(mappo, tmp_path, monkeypatch):
    _point_to_file(mappo)
    monkeypatch.chdir(tmp_path)

    def fewer_agents(spec):
        spec["name"] = "renamed"
        spec["agents"][7]["name"] = "agent_9"

    _scenario_file(tmp_path / "scenario.json", fewer_agents)
    with pytest.raises(
        ValidationError, match=r"name differs; agents\[7\] is named 'agent_9' instead of 'agent_8'"
    ):
        marl.load_checkpoint(mappo)


def test_an_explicit_env_is_the_callers_choice_of_scenario(ppo):
    """A perturbed plant (as compare's robustness rows pass) is not checked against the
    record: only its layout must match."""
    from posc_env.scenarios import paper, perturb

    env = posc_env.parallel_env(
        scenario=perturb(paper(), 0.2, seed=0), dt=0.4, max_cycles=250, interface="v0"
    )
    assert sb3.load_checkpoint(ppo, env) is not None


def test_a_checkpoint_without_a_scenario_record_warns_and_a_malformed_one_is_refused(ppo):
    cfg = _config(ppo)
    del cfg["scenario"]
    _write_config(ppo, cfg)
    with pytest.warns(UserWarning, match=r"config\.json: no scenario record .* 'paper' is used"):
        sb3.load_checkpoint(ppo)
    cfg["scenario"] = {"sha256": 5}
    _write_config(ppo, cfg)
    with pytest.raises(ValidationError, match=r"scenario must be a mapping with its sha256"):
        sb3.load_checkpoint(ppo)
    cfg["scenario"] = {"sha256": "0" * 64, "format": "other/9"}
    _write_config(ppo, cfg)
    with pytest.raises(ValidationError, match=r"scenario record format 'other/9' is not"):
        sb3.load_checkpoint(ppo)


@pytest.mark.slow
def test_every_shipped_checkpoint_records_its_scenario():
    files = sorted(SHIPPED.glob("**/config.json"))  # bench-v0's and each task's own
    assert len(files) > 21 and any(f.parent.parent.name == "random-32" for f in files)
    for cfg_file in files:
        cfg = json.loads(cfg_file.read_text())
        env = posc_env.parallel_env(**checkpoint.env_arguments(cfg["env"]))
        assert cfg["scenario"] == checkpoint.scenario_record(env.scenario), cfg_file


# --- loader configs ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda c: c.__setitem__("args", [1]), r"config\.json: args must be a mapping of the"),
        (
            lambda c: c["env"].__setitem__("foo", 1),
            r"config\.json: env: unknown key\(s\) \['foo'\]",
        ),
        (lambda c: c["env"].__setitem__("render_mode", "human"), r"unknown key\(s\) \['render_m"),
        (lambda c: c["env"].__setitem__("dt", -1.0), r"config\.json: env: .*dt"),
        (lambda c: c["env"].__setitem__("scenario", 3), r"env: scenario must be a registered nam"),
        (lambda c: c["args"].__setitem__("residual", "yes"), r"args\.residual must be true or fal"),
    ],
)
@pytest.mark.parametrize("name", ["ppo_s0", "residual_s0"])
def test_loader_config_errors_are_one_line_naming_the_file(tmp_path, name, edit, match):
    ck = _copy(name, tmp_path / name)
    cfg = _config(ck)
    edit(cfg)
    _write_config(ck, cfg)
    load = load_residual if name.startswith("residual") else sb3.load_checkpoint
    with pytest.raises(ValidationError, match=match) as info:
        load(ck)
    assert "\n" not in str(info.value) and str(ck) in str(info.value)


def test_duplicate_keys_in_checkpoint_json_are_refused(ppo):
    text = (ppo / "config.json").read_text()
    (ppo / "config.json").write_text(
        text.replace('"algo": "ppo",', '"algo": "ppo", "algo": "sac",')
    )
    with pytest.raises(ValidationError, match=r"config\.json: not valid JSON \(duplicate key 'a"):
        sb3.load_checkpoint(ppo)


@pytest.mark.parametrize(
    ("device", "error", "match"),
    [
        ("meta", ValidationError, r"device='meta': meta tensors hold no data"),
        ("xpu", ValidationError, r"device='xpu' is not usable here"),
        ("nonsense", ValidationError, r"device='nonsense' is not a torch device"),
        (3, InputTypeError, r"device must be a string or a torch.device; found int"),
    ],
)
def test_torchrl_env_devices_are_checked_at_construction(device, error, match):
    import torch

    from posc_env.rl.torchrl import PoscTorchRLEnv

    if device == "xpu" and hasattr(torch, "xpu") and torch.xpu.is_available():
        pytest.skip("this machine has an XPU")
    with pytest.raises(error, match=match):
        PoscTorchRLEnv(2, device=device, interface="v0")


# --- saves are atomic -----------------------------------------------------------------------


class _FullDisk:
    """``os.fdopen`` whose files fail every write past ``room`` bytes with ENOSPC, as a full
    disk does (the writers of posc_env.files write through ``os.fdopen``)."""

    def __init__(self, monkeypatch, room: int = 100) -> None:
        real = os.fdopen
        self.room = room

        def fdopen(fd, *args, **kwargs):
            f = real(fd, *args, **kwargs)
            write = f.write
            written = [0]

            def full(data):
                written[0] += len(data)
                if written[0] > self.room:
                    raise OSError(errno.ENOSPC, "No space left on device")
                return write(data)

            f.write = full
            return f

        monkeypatch.setattr(os, "fdopen", fdopen)


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


def test_a_full_disk_never_truncates_the_normalizer(sac, monkeypatch):
    path = sac / "normalizer.json"
    before = path.read_bytes()
    norm = sb3.ObsNormalizer.load(path)
    _FullDisk(monkeypatch)
    with pytest.raises(OSError, match=r"cannot write .*sac/normalizer\.json: No space") as info:
        norm.save(path)
    assert info.value.errno == errno.ENOSPC
    assert path.read_bytes() == before and not _leftovers(sac)


def test_a_full_disk_never_truncates_the_model(ppo, monkeypatch):
    pol = sb3.load_checkpoint(ppo)
    before = (ppo / "model.zip").read_bytes()
    _FullDisk(monkeypatch, room=4096)
    with pytest.raises(OSError, match=r"cannot write .*ppo/model\.zip: No space left"):
        sb3.save_checkpoint_part(ppo, pol.model, None)
    assert (ppo / "model.zip").read_bytes() == before and not _leftovers(ppo)
    monkeypatch.undo()
    assert sb3.load_checkpoint(ppo) is not None  # still the whole checkpoint


@pytest.mark.slow
def test_a_full_disk_never_truncates_a_marl_checkpoint(mappo, monkeypatch):
    pol = marl.load_checkpoint(mappo)
    critics = marl.make_networks(pol.layout, "central", 64, 20.0)[1]
    before = {n: (mappo / n).read_bytes() for n in ("weights.npz", "config.json")}
    _FullDisk(monkeypatch, room=4096)
    with pytest.raises(OSError, match=r"cannot write .*mappo/weights\.npz: No space left"):
        marl.save_checkpoint(mappo, pol.actors, critics, _config(mappo))
    assert {n: (mappo / n).read_bytes() for n in before} == before and not _leftovers(mappo)


def test_a_full_disk_at_the_config_leaves_a_refused_not_a_wrong_checkpoint(mappo, monkeypatch):
    """The weights are written, then config.json fails: the old config stays whole and its
    SHA-256 record refuses the new weights (the pair never loads silently mixed)."""
    pol = marl.load_checkpoint(mappo)
    critics = marl.make_networks(pol.layout, "central", 64, 20.0)[1]  # fresh critics
    before = (mappo / "config.json").read_bytes()
    real = checkpoint.atomic_write_text

    def full(path, text, encoding="utf-8"):
        raise OSError(errno.ENOSPC, f"cannot write {path}: No space left on device")

    monkeypatch.setattr(checkpoint, "atomic_write_text", full)
    with pytest.raises(OSError, match=r"cannot write .*mappo/config\.json: No space left"):
        marl.save_checkpoint(mappo, pol.actors, critics, _config(mappo))
    monkeypatch.setattr(checkpoint, "atomic_write_text", real)
    assert (mappo / "config.json").read_bytes() == before
    with pytest.raises(ValidationError, match=r"weights\.npz: its SHA-256 differs"):
        marl.load_checkpoint(mappo)


def test_save_config_is_atomic_and_records_the_scenario(tmp_path, monkeypatch):
    cfg = {"algo": "ppo", "env": {"dt": 0.4, "max_cycles": 5}}
    written = checkpoint.save_config(tmp_path, cfg)
    assert (
        written["scenario"]["sha256"]
        == checkpoint.scenario_record(posc_env.parallel_env(dt=0.4, interface="v0").scenario)[
            "sha256"
        ]
    )
    before = (tmp_path / "config.json").read_bytes()
    _FullDisk(monkeypatch, room=10)
    with pytest.raises(OSError, match=r"config\.json: No space left on device"):
        checkpoint.save_config(tmp_path, {**cfg, "extra": 1})
    assert (tmp_path / "config.json").read_bytes() == before and not _leftovers(tmp_path)


def test_file_sha256_streams(tmp_path):
    path = tmp_path / "f"
    path.write_bytes(zlib.compress(b"x") * 1000)
    import hashlib

    assert checkpoint.file_sha256(path) == hashlib.sha256(path.read_bytes()).hexdigest()
