"""Hostile input: every defect a clear error naming the field or file, never a silent NaN, a
raw numpy/Python exception, unbounded work, or code run from a file.

Covers the model, file and checkpoint side: the type rule for numbers (strings and bools are not
numbers, :mod:`posc_env.validation`), numbers outside float range, typo'd keys, NaN switching
times, matrices whose exponential overflows, YAML alias bombs, long pulse lists, the shield's
zero-input agents and infeasibility threshold, and checkpoints whose parts do not match their
config.json.
"""

from __future__ import annotations

import copy
import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

import posc_env
from posc_env import scenarios
from posc_env.errors import DiscretisationError, InputTypeError, ValidationError
from posc_env.model.discretisation import disturbance_kernels, quadrature_kernels, zoh
from posc_env.model.disturbance import make_disturbance
from posc_env.model.systems import Agent, Pattern
from posc_env.scenarios import io
from posc_env.validation import as_matrix, check_integer, check_real_scalar

BASE = scenarios.to_dict(scenarios.paper())
HUGE = 10**400


def _with(path, value, spec=BASE):
    out = copy.deepcopy(spec)
    node = out
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return out


# --- the type rule -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "path, value, match",
    [
        (("generator_gain",), "3.0", r"generator_gain must be a number; found '3.0' \(str\)"),
        (("generator_gain",), True, r"generator_gain must be a number; found True \(bool\)"),
        (("gamma",), "4", r"gamma must be a number; found '4'"),
        (("x0_range",), "07", r"x0_range must be a pair \(low, high\); found '07'"),
        (("x0_range",), ["0", 7], r"x0_range\[0\] must be a number; found '0'"),
        (("x0_range",), [0, True], r"x0_range\[1\] must be a number; found True"),
        (("agents", 0, "A", 0, 0), "-2", r"agents\[0\] \(agent_1\): A is not a numeric matrix: "),
        (("agents", 2, "B", 1, 0), True, r"agents\[2\] \(agent_3\): B is not a numeric matrix"),
        (("pattern", "C0"), [["1", "1"]], r"pattern: C0 is not a numeric matrix: C0\[0, 0\]"),
        (("w0",), [["1", 1]] * 8, r"w0 is not a numeric array: w0\[0, 0\] must be a number"),
        (("w0",), {f"agent_{i}": [True, 1] for i in range(1, 9)}, r"w0\['agent_1'\]"),
        (("switching", "period"), "10", r"switching: period must be a number; found '10'"),
        (("switching", "order"), "01", r"switching.order must be a list of graph indices"),
        (("switching", "order"), [True, 0], r"switching.order\[0\]: graph index must be in"),
        (("graphs", 0, 0), [True, 1], r"graphs\[0\]\[0\]: agents are indices or names"),
        (("disturbance",), {"kind": "abs_sin", "amplitude": "1"}, r"amplitude must be a number"),
        (
            ("disturbance",),
            {"kind": "step", "value": "1"},
            r"disturbance: value is not a numeric vector",
        ),
        (("disturbance",), {"kind": "pulse", "width": 1, "count": 2.0}, r"count must be a pos"),
        (("disturbance",), {"kind": "noise", "seed": True}, r"seed must be a nonnegative int"),
        (("disturbance",), {"kind": "noise", "hold": "1"}, r"hold must be a number"),
        (
            ("disturbance",),
            {"kind": "pulse", "intervals": "0123"},
            r"intervals must be a list of \[start, end\] pairs",
        ),
        (("name",), ["x"], r"name must be a string"),
    ],
)
def test_strings_and_bools_are_not_numbers(path, value, match):
    with pytest.raises(InputTypeError, match=match) as info:
        scenarios.from_dict(_with(path, value))
    assert isinstance(info.value, TypeError) and isinstance(info.value, ValueError)


def test_type_rule_helpers():
    assert check_real_scalar(np.float32(0.5), "x") == 0.5
    assert check_real_scalar(np.array(2), "x") == 2.0
    for bad in ("0.1", True, np.bool_(False), None, [1.0], 1j):
        with pytest.raises(InputTypeError, match=r"x must be a number"):
            check_real_scalar(bad, "x")
    for bad in (2.0, "3", True):
        with pytest.raises(InputTypeError, match=r"n must be a positive integer"):
            check_integer(bad, "n", minimum=1)
    with pytest.raises(ValidationError, match=r"n must be a positive integer; found 0"):
        check_integer(0, "n", minimum=1)
    with pytest.raises(InputTypeError, match=r"an array of dtype bool"):
        as_matrix(np.ones((2, 2), dtype=bool), "A")
    with pytest.raises(InputTypeError, match=r"an array of dtype <U1"):
        as_matrix(np.array([["1"]]), "A")
    with pytest.raises(ValidationError, match=r"A must be 2-D; found more than 2 dimension"):
        as_matrix([[[[1.0]]]], "A")


# --- numbers outside float range ------------------------------------------------------------

HUGE_FIELDS = [
    ("agents", 0, "A", 0, 0),
    ("agents", 0, "B", 2, 0),
    ("agents", 0, "C", 0, 2),
    ("agents", 0, "D", 0, 0),
    ("pattern", "A0", 0, 0),
    ("pattern", "C0", 0, 0),
    ("generator_gain",),
    ("gamma",),
    ("w0", 0, 1),
    ("x0_range", 1),
    ("switching", "period"),
]
HUGE_SPECS = [
    ("switching", {"kind": "explicit", "times": [0, HUGE], "graphs": [0, 1]}),
    ("switching", {"kind": "explicit", "times": [0, 5], "graphs": [0, 1], "min_dwell": HUGE}),
    ("switching", {"kind": "random", "min_dwell": HUGE}),
    ("switching", {"kind": "random", "min_dwell": 1, "max_dwell": HUGE}),
    ("disturbance", {"kind": "abs_sin", "amplitude": HUGE}),
    ("disturbance", {"kind": "abs_sin", "frequency": HUGE}),
    ("disturbance", {"kind": "step", "time": HUGE}),
    ("disturbance", {"kind": "step", "value": HUGE}),
    ("disturbance", {"kind": "step", "before": [HUGE]}),
    ("disturbance", {"kind": "pulse", "level": HUGE, "width": 1}),
    ("disturbance", {"kind": "pulse", "width": HUGE}),
    ("disturbance", {"kind": "pulse", "width": 1, "period": HUGE}),
    ("disturbance", {"kind": "pulse", "width": 1, "start": HUGE}),
    ("disturbance", {"kind": "pulse", "intervals": [[0, HUGE]]}),
    ("disturbance", {"kind": "noise", "bound": HUGE}),
    ("disturbance", {"kind": "noise", "hold": HUGE}),
]


@pytest.mark.parametrize("path", HUGE_FIELDS, ids=str)
def test_integers_beyond_float_range_name_the_field(path):
    with pytest.raises(ValidationError, match=r"about 10\^400 is outside the float range"):
        scenarios.from_dict(_with(path, HUGE))


@pytest.mark.parametrize("field, spec", HUGE_SPECS, ids=lambda v: str(v)[:40])
def test_integers_beyond_float_range_in_specs(field, spec):
    with pytest.raises(ValidationError, match=r"about 10\^400 is outside the float range"):
        scenarios.from_dict({**BASE, field: spec})


def test_huge_integer_counts_and_indices_are_errors_too():
    with pytest.raises(ValidationError, match=r"graphs\[0\]\[0\]: agent index .* out of range"):
        scenarios.from_dict(_with(("graphs", 0, 0), [0, HUGE]))
    with pytest.raises(ValidationError, match=r"switching.order\[0\]: graph index must be in"):
        scenarios.from_dict(_with(("switching", "order"), [HUGE]))
    sc = scenarios.from_dict({**BASE, "disturbance": {"kind": "pulse", "width": 1, "count": HUGE}})
    assert sc.disturbance(0.5)[0] == 1.0


# --- typos, NaN switching times ---------------------------------------------------------------


@pytest.mark.parametrize(
    "spec, match",
    [
        (_with(("pattern",), {"A0": [[0]], "c0": [[1]]}), r"pattern: unknown field\(s\) \['c0'\] "
         r"\(did you mean 'C0'\?\)"),
        ({**BASE, "agents": [{**BASE["agents"][0], "DD": [[1]]}, *BASE["agents"][1:]]},
         r"agents\[0\]: unknown field\(s\) \['DD'\] \(did you mean 'D'\?\)"),
        ({**BASE, "generator_gian": 3.0},
         r"scenario spec: unknown field\(s\) \['generator_gian'\] \(did you mean 'generator_gain'"),
        ({**BASE, "switching": {"kind": "periodic", "perod": 3}},
         r"switching: unknown field\(s\) \['perod'\] for kind 'periodic' \(did you mean 'period'"),
        ({**BASE, "disturbance": {"kind": "abs_sin", "ampltude": 3}},
         r"unknown field\(s\) \['ampltude'\] for kind 'abs_sin' \(did you mean 'amplitude'"),
        ({**BASE, 3: 1, "x": 2}, r"scenario spec: unknown field\(s\) \[3, 'x'\]"),
    ],
)  # fmt: skip
def test_typos_are_named(spec, match):
    with pytest.raises(ValidationError, match=match):
        scenarios.from_dict(spec)


def test_nan_switching_times_are_refused(tmp_path):
    bad = {"kind": "explicit", "times": [0.0, float("nan")], "graphs": [0, 1]}
    with pytest.raises(ValidationError, match=r"switching: times\[1\] = nan is not finite"):
        scenarios.from_dict({**BASE, "switching": bad})
    sc = scenarios.from_dict(
        {**BASE, "switching": {"kind": "explicit", "times": [0.0, 2.5], "graphs": [0, 1]}}
    )
    for name in ("s.yaml", "s.json"):  # what save writes, load reads
        assert scenarios.to_dict(io.load(io.save(sc, tmp_path / name))) == scenarios.to_dict(sc)


# --- non-finite discretisation ------------------------------------------------------------------


def test_stiff_matrices_are_refused_naming_agent_and_period():
    A = np.array([[-1e40, 1.0], [0.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DiscretisationError, match=r"agent_3: the zero-order hold .* h = 0.1 s"):
        zoh(A, B, 0.1, where="agent_3")
    with pytest.raises(DiscretisationError, match=r"agent_3: the disturbance kernel .* h = 0.1"):
        disturbance_kernels(A, B, 0.1, 0.01, where="agent_3")
    with pytest.raises(DiscretisationError, match=r"agent_3: the quadrature weights .* h = 2"):
        quadrature_kernels(np.array([[400.0]]), np.array([[1.0]]), 2.0, where="agent_3")


def test_env_refuses_an_agent_whose_exponential_overflows():
    spec = _with(("agents", 0, "A", 0, 0), -1e40)
    sc = scenarios.from_dict(spec)  # finite and Metzler: the model is valid ...
    with pytest.raises(DiscretisationError, match=r"agent_1: .* h = 0\.1 s is not finite"):
        env = posc_env.parallel_env(
            scenario=sc, dt=0.1, max_cycles=3, interface="v0"
        )  # ... not its sampling
        env.reset(seed=0)
        env.step({a: np.zeros(1) for a in env.agents})


# --- bounded work -----------------------------------------------------------------------------


def test_pulse_lists_are_searched_not_scanned():
    """8,000 intervals: breakpoints and levels by bisection, equal to the brute-force answer."""
    rng = np.random.default_rng(0)
    edges = np.cumsum(rng.uniform(0.001, 0.01, 16_000))
    iv = edges.reshape(-1, 2).tolist()
    d = make_disturbance({"kind": "pulse", "level": 2.0, "intervals": iv}, 1)
    flat = [e for ab in iv for e in ab]
    for t0, t1 in [(0.0, 0.05), (3.3, 3.9), (edges[-1] - 0.1, edges[-1] + 1), (10.0, 80.0)]:
        assert d.breakpoints(t0, t1) == [e for e in flat if t0 < e < t1]
    for t in rng.uniform(0, edges[-1] + 1, 300).tolist() + flat[:50]:
        on = any(a <= t < b for a, b in iv)
        assert d(t)[0] == (2.0 if on else 0.0), t


def test_yaml_alias_bomb_is_refused(tmp_path):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for prev, cur in zip("abcdefgh", "bcdefghi", strict=True):
        lines.append(f"{cur}: &{cur} [{','.join(['*' + prev] * 9)}]")
    p = tmp_path / "bomb.yaml"
    p.write_text("\n".join(lines) + "\n")
    assert p.stat().st_size < 800
    with pytest.raises(ValidationError, match=r"bomb\.yaml: .* YAML aliases \(\*a\) are not acc"):
        io.load(p)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, text, match",
    [
        ("deep.json", "[" * 100_000 + "]" * 100_000, r"deep\.json: the JSON document is nested"),
        ("deep.yaml", "[" * 5_000 + "]" * 5_000, r"deep\.yaml: the YAML document is nested"),
        ("big.json", '{"name": ' + "1" * 5000 + "}", r"big\.json: not a valid JSON value"),
        ("big.yaml", "name: " + "1" * 5000 + "\n", r"big\.yaml: not a valid YAML value"),
        ("bin.yaml", b"\xff\xfe", r"bin\.yaml: not UTF-8 text"),
    ],
)
def test_pathological_files_are_refused(tmp_path, name, text, match):
    p = tmp_path / name
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    with pytest.raises(ValidationError, match=match):
        io.load(p)


def test_file_errors_keep_their_type(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps({**BASE, "generator_gain": "3"}))
    with pytest.raises(InputTypeError, match=r"s\.json: generator_gain must be a number"):
        io.load(p)


# --- shield -------------------------------------------------------------------------------------


def _zero_input_scenario():
    spec = copy.deepcopy(BASE)
    spec["agents"][7]["B"] = [[], []]  # agent_8 (the last) has no input
    return scenarios.from_dict(spec)


def test_shield_supports_zero_input_agents_last():
    from posc_env.safety.shield import PositivityShield

    env = posc_env.parallel_env(
        scenario=_zero_input_scenario(), dt=0.4, max_cycles=3, interface="v0"
    )
    eng = env.engine
    shield = PositivityShield(eng, 0.4, 50.0)
    S, M = int(eng.x_start[-1]), int(eng.u_start[-1])
    assert M == 7
    x = np.ones((S, 2))
    x[-2:, 1] = -1.0  # agent_8 negative in copy 1: infeasible, nothing to change
    res = shield.project(x, np.full((M, 2), -50.0))
    assert res.u.shape == (7, 2)
    np.testing.assert_array_equal(res.infeasible[-1], [False, True])
    np.testing.assert_array_equal(res.shift[-1], [0.0, 0.0])
    assert not res.active[-1].any() and res.active[:-1].all()
    nxt = eng.agent_matrices(0.4)[0] @ x[:, :1] + eng.agent_matrices(0.4)[1] @ res.u[:, :1]
    assert nxt.min() >= 0.0


def test_shield_infeasibility_has_its_own_threshold():
    from posc_env.safety import positivity_shield
    from posc_env.safety.shield import INFEASIBLE_TOL

    env = positivity_shield(
        posc_env.parallel_env(dt=0.4, max_cycles=3, positivity_tol=0.5, interface="v0")
    )
    assert env.shield.tol == INFEASIBLE_TOL


# --- model construction ---------------------------------------------------------------------


def test_agent_and_pattern_refuse_wrong_types_by_type():
    with pytest.raises(InputTypeError, match=r"agent_x: B is not a numeric matrix"):
        Agent("agent_x", [[-1.0]], [[None]], [[1.0]], [[1.0]])
    with pytest.raises(InputTypeError, match=r"pattern: A0 is not a numeric matrix"):
        Pattern({"a": 1}, [[1.0]])


# --- checkpoints --------------------------------------------------------------------------------

sb3 = pytest.importorskip("posc_env.rl.sb3")


@pytest.fixture
def ckpt(tmp_path):
    """A copy of a shipped checkpoint with a normalizer (sac_s0) that tests may damage."""
    dst = tmp_path / "sac"
    shutil.copytree("checkpoints/sac_s0", dst)
    return dst


def _config(ck):
    return json.loads((ck / "config.json").read_text())


def _write_config(ck, cfg):
    (ck / "config.json").write_text(json.dumps(cfg))


def _rehash(ck, name):
    cfg = _config(ck)
    cfg["files"][name]["sha256"] = sb3.file_sha256(ck / name)
    _write_config(ck, cfg)


@pytest.mark.slow
def test_shipped_checkpoints_load_pickle_free(monkeypatch):
    """Loading never calls pickle or cloudpickle (torch's weights_only loader aside)."""
    import pickle

    import cloudpickle

    def refuse(*args, **kwargs):
        raise AssertionError("unpickled during load_checkpoint")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(cloudpickle, "loads", refuse)
    from posc_env.rl import marl
    from posc_env.rl.residual import load_residual

    # bench-v0's checkpoints/<key>_s<seed> and each task's own checkpoints/<task>/<key>_s<seed>
    folders = sorted(f.parent for f in Path("checkpoints").glob("**/config.json"))
    assert {d.name.rsplit("_s", 1)[0] for d in folders} >= {"ppo", "sac", "mappo", "ippo"}
    assert {d.parent.name for d in folders} >= {"checkpoints", "paper-output", "random-128"}
    for d in folders:
        cfg = json.loads((d / "config.json").read_text())
        if cfg["algo"] in ("mappo", "ippo"):  # TorchRL's networks: weights.npz, no pickle
            assert marl.load_checkpoint(d) is not None
            continue
        if cfg["args"].get("residual"):  # the reference plus the loaded correction
            assert load_residual(d).residual is not None
            continue
        pol = sb3.load_checkpoint(d)
        if cfg["normalize"] and d.parent.name == "checkpoints":  # bench-v0's observations
            assert pol.normalizer is not None and pol.normalizer.obs_dim == 16


def test_converted_checkpoints_give_the_actions_they_gave():
    """The normalizer.json of a shipped checkpoint holds the pickled statistics exactly (JSON
    floats round-trip), so its actions are those of the pickle-era loader."""
    pol = sb3.load_checkpoint("checkpoints/sac_s0")
    data = json.loads(Path("checkpoints/sac_s0/normalizer.json").read_text())
    np.testing.assert_array_equal(pol.normalizer.mean, np.array(data["mean"]))
    obs = np.zeros((1, 16), dtype=np.float32)
    obs[0, 8] = 1.0
    a1 = pol.model.predict(pol.normalizer.normalize_obs(obs), deterministic=True)[0]
    a2 = pol.model.predict(pol.normalizer.normalize_obs(obs), deterministic=True)[0]
    np.testing.assert_array_equal(a1, a2)


def test_missing_normalizer_is_refused(ckpt):
    (ckpt / "normalizer.json").unlink()
    with pytest.raises(ValidationError, match=r"normalizer\.json: missing, but config\.json says"):
        sb3.load_checkpoint(ckpt)


def test_foreign_normalizer_is_refused(ckpt):
    shutil.copy("checkpoints/sac_s1/normalizer.json", ckpt / "normalizer.json")
    with pytest.raises(ValidationError, match=r"normalizer\.json: its SHA-256 differs .* replaced"):
        sb3.load_checkpoint(ckpt)


def test_normalizer_where_none_was_trained_is_refused(ckpt):
    cfg = _config(ckpt)
    cfg["normalize"] = False
    _write_config(ckpt, cfg)
    with pytest.raises(ValidationError, match=r"normalizer\.json: present, but config\.json says"):
        sb3.load_checkpoint(ckpt)


def test_swapped_algorithm_is_refused(ckpt):
    shutil.copy("checkpoints/ppo_s0/model.zip", ckpt / "model.zip")
    match = r"model\.zip: the policy class is not .*SACPolicy, the sac policy that"
    with pytest.raises(ValidationError, match=match + r" config\.json names \(it is a ppo model\)"):
        sb3.load_checkpoint(ckpt)


def test_wrong_env_layout_is_refused(ckpt):
    env = posc_env.parallel_env(
        scenario=scenarios.random_scenario(3, seed=0), dt=0.4, max_cycles=5, interface="v0"
    )
    with pytest.raises(ValidationError, match=r"config\.json: layout: .* \(wrong env layout\)"):
        sb3.load_checkpoint(ckpt, env=env)
    cfg = _config(ckpt)
    cfg["env"]["observation"] = "output"  # another layout than the one trained on
    _write_config(ckpt, cfg)
    with pytest.raises(ValidationError, match=r"wrong env layout"):
        sb3.load_checkpoint(ckpt)


@pytest.mark.parametrize("cut", [0.5, 0.99])
def test_truncated_zip_is_refused(ckpt, cut):
    data = (ckpt / "model.zip").read_bytes()
    (ckpt / "model.zip").write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(
        ValidationError, match=r"model\.zip: (not a readable zip|the archive has).*trun"
    ):
        sb3.load_checkpoint(ckpt)


@pytest.mark.parametrize("name", ["config.json", "normalizer.json"])
def test_truncated_json_is_refused(ckpt, name):
    text = (ckpt / name).read_text()
    (ckpt / name).write_text(text[: len(text) // 2])
    with pytest.raises(ValidationError, match=rf"{name.replace('.', '[.]')}: not valid JSON .*"):
        sb3.load_checkpoint(ckpt)


@pytest.mark.parametrize("key", ["algo", "env", "action_scale", "normalize"])
def test_missing_config_keys_are_named(ckpt, key):
    cfg = _config(ckpt)
    del cfg[key]
    _write_config(ckpt, cfg)
    with pytest.raises(ValidationError, match=rf"config\.json: missing key '{key}'"):
        sb3.load_checkpoint(ckpt)


def test_missing_normalizer_keys_and_bad_values_are_named(ckpt):
    data = json.loads((ckpt / "normalizer.json").read_text())
    (ckpt / "normalizer.json").write_text(json.dumps({k: v for k, v in data.items() if k != "var"}))
    with pytest.raises(ValidationError, match=r"normalizer\.json: missing field\(s\) \['var'\]"):
        sb3.load_checkpoint(ckpt)
    data["var"][3] = -1.0
    (ckpt / "normalizer.json").write_text(json.dumps(data))
    with pytest.raises(ValidationError, match=r"normalizer\.json: ObsNormalizer: var must be non"):
        sb3.load_checkpoint(ckpt)


def test_legacy_pickle_checkpoint_is_refused_with_the_way_out(ckpt):
    (ckpt / "normalizer.json").unlink()
    (ckpt / "vecnormalize.pkl").write_bytes(b"not opened")
    with pytest.raises(ValidationError, match=r"vecnormalize\.pkl: a pickled normalizer; .*conv"):
        sb3.load_checkpoint(ckpt)
    cfg = _config(ckpt)
    del cfg["files"]
    _write_config(ckpt, cfg)
    with pytest.raises(ValidationError, match=r"no 'files' and 'layout' records"):
        sb3.load_checkpoint(ckpt)


def _rewrite_zip(path, member, transform):
    with zipfile.ZipFile(path) as z:
        items = {n: z.read(n) for n in z.namelist()}
    items[member] = transform(items[member])
    with zipfile.ZipFile(path, "w") as z:
        for n, b in items.items():
            z.writestr(n, b)


def test_unknown_pickled_entries_are_refused(ckpt):
    def add(raw):
        data = json.loads(raw)
        data["evil"] = {":type:": "<class 'os.system'>", ":serialized:": "gAWVAAAAAAAAAAAu"}
        return json.dumps(data).encode()

    _rewrite_zip(ckpt / "model.zip", "data", add)
    _rehash(ckpt, "model.zip")
    with pytest.raises(ValidationError, match=r"pickled entries \['evil'\] .* refusing to unpick"):
        sb3.load_checkpoint(ckpt)


def test_nan_weights_are_refused(ckpt):
    import io as _io

    import torch

    def poison(raw):
        state = torch.load(_io.BytesIO(raw), weights_only=True)
        key = next(k for k, v in state.items() if v.is_floating_point())
        state[key] = torch.full_like(state[key], float("nan"))
        buf = _io.BytesIO()
        torch.save(state, buf)
        return buf.getvalue()

    _rewrite_zip(ckpt / "model.zip", "policy.pth", poison)
    _rehash(ckpt, "model.zip")  # as if training itself had diverged
    with pytest.raises(ValidationError, match=r"model\.zip: weights '.*' hold NaN or infinite"):
        sb3.load_checkpoint(ckpt)


def test_checkpoint_round_trip_through_the_writer(tmp_path):
    """What train/common.py writes, load_checkpoint reads back (the same actions)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    env = posc_env.parallel_env(dt=0.4, max_cycles=5, interface="v0")
    venv = VecNormalize(sb3.SharedPolicyVecEnv([env], action_scale=20.0))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, device="cpu", seed=0)
    model.learn(32)
    norm = sb3.ObsNormalizer.from_vecnormalize(venv)
    files = sb3.save_checkpoint_part(tmp_path, model, norm)
    cfg = {
        "algo": "ppo",
        "mode": "shared",
        "env": {"dt": 0.4, "max_cycles": 5},
        "action_scale": 20.0,
        "normalize": True,
        "files": files,
        "layout": sb3.layout_record(env),
    }
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    pol = sb3.load_checkpoint(tmp_path)
    obs, _ = env.reset(seed=0)
    direct = sb3.SharedPolicy(model, env, 20.0, norm)
    a, _ = pol.predict(obs, deterministic=True)
    b, _ = direct.predict(obs, deterministic=True)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
