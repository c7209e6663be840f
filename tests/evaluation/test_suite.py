"""The task suite posc-suite-v0: its registry, the score arithmetic (the cost ratio, the gap
closed to an oracle, the zero-normalised score), the tables and figures, and ``--suite --quick``."""

import json
import pathlib

import numpy as np
import pytest

from posc_env.envs import configs
from posc_env.errors import ValidationError
from posc_env.evaluation import suite as S

ROOT = pathlib.Path(__file__).resolve().parents[2]


# --- the tasks ------------------------------------------------------------------------------------


@pytest.mark.slow
def test_every_task_is_a_registered_env_config():
    assert len(S.tasks()) >= 8
    for t in S.tasks():
        assert t.config == "suite-v0/" + t.name
        assert configs.get(t.config) == t.env
        assert t.episodes >= 2 and t.quick_episodes >= 2 and t.seed >= 0
        env = configs.make(t.config)
        assert (env.dt, env.max_cycles) == (t.env["dt"], t.env["max_cycles"])


def test_the_suite_spans_what_is_hard():
    envs = {t.name: t.env for t in S.tasks()}
    rels = sorted(t.rel for t in S.tasks() if t.rel)
    assert rels == [0.1, 0.3]
    assert {e["disturbance"] for e in envs.values() if isinstance(e["disturbance"], str)} >= {
        "none",
        "abs_sin",
    }
    assert any(e["observation"] == "output" for e in envs.values())
    assert any(e["positivity"] == "terminate" for e in envs.values())
    assert {e["scenario"] for e in envs.values()} >= {"random-32", "random-128"}
    assert S.WORST_CASE_DISTURBANCE in [e["disturbance"] for e in envs.values()]


def test_unknown_task_names_the_suite():
    assert S.task("suite-v0/paper-d0") is S.task("paper-d0")
    with pytest.raises(ValidationError, match="unknown suite task 'nope'; posc-suite-v0 has"):
        S.task("nope")


def test_uncertain_tasks_draw_the_plants_of_the_episode_seed():
    from posc_env.scenarios import paper, perturb, to_dict

    nominal = paper()
    t = S.task("paper-uncertain-30")
    assert to_dict(t.plant(nominal, 10_003)) == to_dict(perturb(nominal, 0.3, seed=10_003))
    assert S.task("paper-d0").plant(nominal, 10_003) is nominal


@pytest.mark.slow
def test_frozen_worst_case_is_at_least_as_bad_as_the_searched_families():
    """The frozen pulse beats a (small) search over steps and |sin(w t)| for the anchor."""
    import posc_env
    from posc_env.control import design
    from posc_env.evaluation.metrics import l2_gain
    from posc_env.evaluation.worst_case import worst_case_gain
    from posc_env.policies.reference import ReferencePolicy

    kw = configs.resolve(configs.get("bench-v0"))
    env0 = posc_env.parallel_env(disturbance="none", **kw)
    pol = ReferencePolicy(env0, gains=design(env0.scenario, feedback="state", dt=0.4))
    envd = posc_env.parallel_env(disturbance=S.WORST_CASE_DISTURBANCE, **kw)
    frozen = l2_gain(posc_env.rollout(envd, pol, seed=0), posc_env.rollout(env0, pol, seed=0))
    found = worst_case_gain(kw, pol, families=("step", "abs_sin"), grid_points=3,
                            refine_evaluations=0)  # fmt: skip
    assert frozen["overall"] >= found.best.gain
    # the same energy as |sin(0.01 t)| over the 100 s horizon, to 1 %
    energy = 50.0 - np.sin(2.0) / 0.04
    d = S.WORST_CASE_DISTURBANCE
    assert d["level"] ** 2 * d["width"] == pytest.approx(energy, rel=0.01)


# --- the score arithmetic -------------------------------------------------------------------------


def test_normalised_scores_by_hand():
    # (J_zero - J) / (J_zero - J_ref) per episode: (200-50)/100, (200-100)/100, (300-0)/150, ...
    s = S.normalised_scores([50, 100, 0, 300], [200, 200, 300, 200], [100, 100, 150, 100])
    np.testing.assert_array_equal(s, [1.5, 1.0, 2.0, -1.0])
    np.testing.assert_array_equal(S.normalised_scores([7.0], [7.0], [3.0]), [0.0])
    np.testing.assert_array_equal(S.normalised_scores([3.0], [7.0], [3.0]), [1.0])


def test_cost_ratios_by_hand():
    # J_anchor / J per episode: 100/50, 100/100, 100/400, 30/60; a diverging episode (J = inf) is 0
    r = S.cost_ratios([50.0, 100.0, 400.0, 60.0, np.inf], [100.0, 100.0, 100.0, 30.0, 100.0])
    np.testing.assert_array_equal(r, [2.0, 1.0, 0.25, 0.5, 0.0])


def test_iqm_of_cost_ratios_by_hand():
    # two tasks x four runs; sorted: 0.1 0.25 | 0.5 0.8 1.0 1.25 | 2.0 4.0 -> IQM = 3.55 / 4
    j_anchor = np.array([[100.0, 10.0], [100.0, 10.0], [100.0, 10.0], [100.0, 10.0]])
    j = np.array([[400.0, 100.0], [200.0, 80.0], [125.0, 2.5], [50.0, 10.0]])
    m = np.column_stack([S.cost_ratios(j[:, k], j_anchor[:, k]) for k in range(2)])
    np.testing.assert_allclose(m, [[0.25, 0.1], [0.5, 0.125], [0.8, 4.0], [2.0, 1.0]])
    m[1, 1] = 1.25  # J = 8 instead of 80
    est = S.aggregate(m, reps=200, seed=0)
    assert est["iqm"].value == pytest.approx((0.5 + 0.8 + 1.0 + 1.25) / 4)
    assert est["mean"].value == pytest.approx(9.9 / 8)
    assert est["iqm"].lo <= est["iqm"].value <= est["iqm"].hi


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([1.0, 2.0], [3.0]), "task x: J and J_anchor have 2, 1 episodes"),
        (([np.nan], [3.0]), "task x: J has a non-finite value"),
        (([1.0], [np.inf]), "task x: J_anchor has a non-finite value"),
        (([1.0, 0.0], [3.0, 3.0]), "task x: episode 1: J = 0 is not positive"),
        (([1.0], [-1.0]), "task x: episode 0: J_anchor = -1 is not positive"),
    ],
)
def test_cost_ratios_refuse(args, match):
    with pytest.raises(ValidationError, match=match):
        S.cost_ratios(*args, where="task x")


def test_gap_closed_by_hand():
    # (J_anchor - J) / (J_anchor - J_oracle): a made-up oracle at 80 against an anchor at 100
    g = S.gap_closed([90.0, 100.0, 80.0, 120.0, 60.0], [100.0] * 5, [80.0] * 5)
    np.testing.assert_allclose(g, [0.5, 0.0, 1.0, -1.0, 2.0])
    with pytest.raises(ValidationError, match=r"episode 1: the oracle .* not better than the"):
        S.gap_closed([90.0, 90.0], [100.0, 100.0], [80.0, 100.0], where="t")
    with pytest.raises(ValidationError, match="J_oracle has a non-finite value"):
        S.gap_closed([90.0], [100.0], [np.nan])


def rliable_intervals(m, func, reps, seed):
    """rliable's own stratified bootstrap, seeded (rliable 1.2 draws the run indices from the
    global np.random and ignores its random_state: draw them from the bootstrap's generator)."""
    from rliable import library as rly

    class Seeded(rly.StratifiedBootstrap):
        def update_indices(self):
            idx = self.generator.integers(0, self._num_items, self._args_shape)
            return (idx, *self._strata_indices)

    bs = Seeded(m, seed=np.random.default_rng(seed))
    return bs.conf_int(func, reps=reps, size=0.95, method="percentile")


@pytest.mark.parametrize("shape", [(30, 1), (10, 9), (3, 2)])
def test_intervals_are_rliables_stratified_bootstrap(shape):
    """The suite draws all resamples at once; they and the intervals are rliable's, one rep
    at a time, to rounding."""
    from rliable import library as rly
    from rliable import metrics

    m = np.random.default_rng(1).lognormal(size=shape)
    est = S.aggregate(m, reps=300, seed=7)
    ref = rliable_intervals(
        m, lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)]), 300, 7
    )
    np.testing.assert_allclose([est["iqm"].lo, est["mean"].lo], ref[0], rtol=1e-12)
    np.testing.assert_allclose([est["iqm"].hi, est["mean"].hi], ref[1], rtol=1e-12)
    taus = np.array([0.5, 1.0, 2.0])
    _, band = S.profile(m, taus, reps=300, seed=3)
    ref = rliable_intervals(m, lambda x: rly.score_distributions(x, taus), 300, 3)
    np.testing.assert_allclose(band, ref, rtol=1e-12)


def test_the_docstring_examples_run():
    import doctest

    result = doctest.testmod(S)
    assert result.attempted >= 3 and result.failed == 0


def test_safe_scores_by_hand():
    safe = S.safe_scores([1.5, 1.0, 2.0, -1.0], [False, True, False, False])
    np.testing.assert_array_equal(safe, [1.5, 0.0, 2.0, -1.0])


@pytest.mark.slow
def test_iqm_and_mean_by_hand():
    # 8 scores: the IQM drops the lowest and highest two -> mean(2, 3, 4, 5) = 3.5; mean 121 / 8
    m = np.array([[0.0, 4.0], [1.0, 5.0], [2.0, 6.0], [100.0, 3.0]])
    assert S.iqm(m) == pytest.approx(3.5)
    est = S.aggregate(m, reps=200, seed=0)
    assert est["iqm"].value == pytest.approx(3.5)
    assert est["mean"].value == pytest.approx(121.0 / 8)
    for e in est.values():
        assert e.lo <= e.value <= e.hi
    assert S.aggregate(m, reps=200, seed=0) == est  # seeded
    one = S.aggregate(np.array([[2.0, 4.0]]), reps=10, seed=0)  # one run: no interval
    assert one["mean"] == S.Estimate(3.0, 3.0, 3.0)


def test_profile_by_hand():
    m = np.array([[0.0, 1.0], [0.5, 2.0]])
    p, band = S.profile(m, np.array([-1.0, 0.25, 1.0, 5.0]), reps=50, seed=0)
    np.testing.assert_allclose(p, [1.0, 0.75, 0.25, 0.0])  # fraction of scores above tau
    assert band.shape == (2, 4)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (([1.0, 2.0], [3.0], [1.0]), "task x: J, J_zero and J_ref have 2, 1, 1 episodes"),
        (([np.nan], [3.0], [1.0]), "task x: J has a non-finite value"),
        (([1.0], [3.0], [np.inf]), "task x: J_ref has a non-finite value"),
        (([1.0, 1.0], [3.0, 3.0], [1.0, 3.0]), "task x: episode 1: the anchor .* not better"),
    ],
)
def test_normalised_scores_refuse(args, match):
    with pytest.raises(ValidationError, match=match):
        S.normalised_scores(*args, where="task x")


def test_safe_scores_and_aggregate_refuse():
    with pytest.raises(ValidationError, match="safe_scores: 2 scores and 1 violation flags"):
        S.safe_scores([1.0, 2.0], [True])
    with pytest.raises(ValidationError, match=r"aggregate: expected a \(runs, tasks\) matrix"):
        S.aggregate(np.zeros(3), reps=10, seed=0)


# --- the command ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_suite_quick_end_to_end(tmp_path, monkeypatch):
    """``--suite --quick`` with no --out writes runs/suite-quick/ under the working folder; the
    anchor's cost ratio is 1.0 on every episode of every task and zero input's zero-normalised
    score 0.0, by construction; the MPC oracle runs on every task, below the anchor's J on every
    episode, and every policy's gap closed is reported against it (1.0 for the oracle, 0.0 for
    the anchor)."""
    from baselines import compare

    monkeypatch.chdir(tmp_path)
    argv = ["--suite", "--quick", "--progress-bar", "false", "--bootstrap", "50"]
    report = compare.main([*argv, "--train-seeds", "1", "--checkpoints", str(ROOT / "checkpoints")])
    out = tmp_path / "runs" / "suite-quick"
    for name in ("suite.md", "suite.json", "suite.csv", "performance_profiles.png",
                 "suite_costs.png"):  # fmt: skip
        assert (out / name).is_file(), name
    assert not (tmp_path / "results").exists()
    data = json.loads((out / "suite.json").read_text())
    assert data["suite"] == S.SUITE
    assert [t["name"] for t in data["tasks"]] == [t.name for t in S.tasks()]
    for t in data["tasks"]:
        eps = data["episodes"][t["name"]]
        assert eps[t["anchor"]]["ratio"] == [1.0] * len(t["seeds"])
        assert eps[t["anchor"]]["zero_score"] == [1.0] * len(t["seeds"])
        assert eps["zero"]["zero_score"] == [0.0] * len(t["seeds"])
        assert all(0 < r < 1 for r in eps["zero"]["ratio"])
        assert t["oracle"] == "mpc-oracle"
        oracle, anchor = eps["mpc-oracle"], eps[t["anchor"]]
        assert all(jo < ja for jo, ja in zip(oracle["J"], anchor["J"], strict=True))
        assert oracle["gap_closed"] == [1.0] * len(t["seeds"])
        assert anchor["gap_closed"] == [0.0] * len(t["seeds"])
        assert not any(oracle["violated"])
        feedback = "state" if t["env"]["observation"] == "state" else "output"
        assert t["anchor"] == f"reference_{feedback}_sampled"
    rows = {(r["task"], r["policy"]): r for r in data["per_task"]}
    assert rows[("paper-d0", "ppo")]["status"] == "ok"
    assert rows[("paper-terminate", "sac")]["status"] == "ok"
    # Every learner has a row on every task: the bench-v0 checkpoints where the layout is
    # theirs, each task's own (checkpoints/<task>/, train.tasks) elsewhere; independent PPO
    # is left out of the random scenarios, with the reason.
    learners = [k for k, v in data["policies"].items() if k.split("_")[0] in
                {"ppo", "sac", "mappo", "ippo", "residual"}]  # fmt: skip
    assert {"ppo", "ppo_lag", "sac", "mappo", "ippo", "residual", "ppo_ind"} <= set(learners)
    for (task, key), row in rows.items():
        if key not in learners:
            continue
        if key == "ppo_ind" and task.startswith("random"):
            assert row["status"] == "n/a" and "one SB3 model per agent" in row["reason"]
        else:
            assert row["status"] == "ok", (task, key, row.get("reason"))
    tasks = {t["name"]: t for t in data["tasks"]}
    for task in ("paper-output", "random-32", "random-128"):
        assert tasks[task]["checkpoints"]["ppo"] == str(ROOT / "checkpoints" / task)
    assert tasks["paper-d0"]["checkpoints"]["ppo"] == str(ROOT / "checkpoints")
    assert rows[("paper-output", "reference_state_designed")]["status"] == "n/a"
    agg = {(r["task_set"], r["policy"]): r for r in data["aggregate"]}
    assert agg[("all 9 tasks", "anchor")]["iqm"] == 1.0
    assert agg[("all 9 tasks", "zero")]["zero_iqm"] == 0.0
    assert agg[("all 9 tasks", "zero")]["mean"] < 0.05
    md = (out / "suite.md").read_text()
    assert "<!-- suite-aggregate:start -->" in md and "| paper-d0 |" in md
    csv_head = (out / "suite.csv").read_text().splitlines()[0]
    assert csv_head.startswith("task,policy,label,status")
    assert report["timing"]["total_s"] > 0


def test_suite_refuses_retrain():
    from baselines import compare

    with pytest.raises(ValidationError, match="--suite evaluates the shipped"):
        compare.main(["--suite", "--retrain", "--out", "unused"])


def test_suite_page_shows_the_generated_aggregate_table():
    """docs/suite.md's suite block is results/suite.md's aggregate table, as generated."""
    start, end = "<!-- suite-aggregate:start -->\n", "\n<!-- suite-aggregate:end -->"
    page = (ROOT / "docs" / "suite.md").read_text(encoding="utf-8")
    results = (ROOT / "results" / "suite.md").read_text(encoding="utf-8")
    block = page.split(start, 1)[1].split(end, 1)[0]
    assert block == results.split(start, 1)[1].split(end, 1)[0]


def test_missing_anchor_names_the_cause():
    """When the anchor could not be built, the task's error carries the reason (the design's own
    message), not only the anchor's name."""
    from baselines import suite as runner

    cause = "agent_1: the sampled design at h = 0.4 is infeasible"
    with pytest.raises(
        ValidationError,
        match=r"task paper-output: the anchor "
        r"reference_output_sampled is not available: agent_1: the sampled design",
    ):
        runner.run_task(S.task("paper-output"), [], {"reference_output_sampled": cause}, 1, None)
    with pytest.raises(ValidationError, match=r"is not available \(no such policy\)"):
        runner.run_task(S.task("paper-output"), [], {}, 1, None)


# --- the scores in the tables, with and without an oracle row ----------------------------------


def synthetic(oracle: bool) -> tuple[list, dict]:
    """Made-up episodes on every task: zero input, the anchor, a learner (two groups) and, with
    ``oracle``, an oracle row; what ``run_task`` returns, scored by ``score_episodes``."""
    from baselines import suite as runner
    from baselines.entries import Entry

    entries = [
        Entry("zero", "zero input", "heuristic", None),
        Entry("reference_state_sampled", "anchor (state)", "reference", None),
        Entry("reference_output_sampled", "anchor (output)", "reference", None),
        Entry("ppo", "PPO", "rl", [(0, None), (1, None)]),
    ]
    if oracle:
        entries.append(Entry("mpc", "MPC (oracle)", "oracle", None, oracle=True))
    results = {}
    for t in S.tasks():
        anchor = runner.ANCHOR.format(t.feedback)
        js = {"zero": [1000.0, 2000.0], anchor: [100.0, 200.0], "ppo": [50.0, 400.0, 100.0, 100.0]}
        if oracle:
            js["mpc"] = [80.0, 100.0]
        raw = {}
        for key, j in js.items():
            groups = [0, 0, 1, 1] if len(j) == 4 else [0, 0]
            raw[key] = {"group": groups, "seed": [0, 1] * (len(j) // 2), "J": j,
                        "violated": [False] * len(j), "violating_steps_pct": [0.0] * len(j),
                        "terminated": [False] * len(j)}  # fmt: skip
        runner.score_episodes(t.name, raw, anchor, "mpc" if oracle else None)
        na = {k: "n/a here" for k in ("reference_state_sampled", "reference_output_sampled")}
        na.pop(anchor)
        results[t.name] = {"anchor": anchor, "oracle": "mpc" if oracle else None,
                           "episodes": raw, "na": na}  # fmt: skip
    return entries, results


def test_oracle_row_fills_the_gap_closed_column():
    from baselines import suite as runner

    entries, results = synthetic(oracle=True)
    ppo = results["paper-d0"]["episodes"]["ppo"]
    np.testing.assert_allclose(ppo["ratio"], [2.0, 0.5, 1.0, 2.0])  # 100/50, 200/400, ...
    np.testing.assert_allclose(ppo["zero_score"], [950 / 900, 1600 / 1800, 1.0, 1900 / 1800])
    np.testing.assert_allclose(ppo["gap_closed"], [2.5, -2.0, 0.0, 1.0])  # (100-50)/(100-80)...
    rows = runner.per_task_rows(entries, results, reps=20, seed=0)
    row = next(r for r in rows if (r["task"], r["policy"]) == ("paper-d0", "ppo"))
    # IQM of 4 values drops one at each end: mean(1.0, 2.0) and mean(0.0, 1.0)
    assert row["ratio_iqm"] == pytest.approx(1.5) and row["gap_closed_iqm"] == pytest.approx(0.5)
    oracle_row = next(r for r in rows if (r["task"], r["policy"]) == ("paper-d0", "mpc"))
    assert oracle_row["oracle"] and oracle_row["gap_closed_iqm"] == pytest.approx(1.0)
    table = runner.task_table(rows, "paper-d0", oracle=True)
    assert "gap closed IQM" in table and "MPC (oracle) (oracle)" in table
    agg = runner.aggregate_rows(entries, results, reps=20, seed=0)
    assert all("gap_closed_iqm" in r for r in agg)
    assert "gap closed IQM" in runner.aggregate_table(agg)


def test_without_an_oracle_no_gap_closed_number_is_made_up():
    from baselines import suite as runner

    entries, results = synthetic(oracle=False)
    assert "gap_closed" not in results["paper-d0"]["episodes"]["ppo"]
    assert not runner.has_oracle(results)
    rows = runner.per_task_rows(entries, results, reps=20, seed=0)
    assert not any("gap_closed_iqm" in r for r in rows)
    agg = runner.aggregate_rows(entries, results, reps=20, seed=0)
    assert "gap closed" not in runner.aggregate_table(agg)
    assert "gap closed" not in runner.task_table(rows, "paper-d0")
    # a table asked for the column says "no oracle" in every cell rather than a number
    with_column = runner.task_table(rows, "paper-d0", oracle=True)
    assert with_column.count(runner.NO_ORACLE) == 3  # zero, anchor, PPO


def test_cost_figure_is_written(tmp_path):
    from baselines import suite as runner

    entries, results = synthetic(oracle=True)
    rows = runner.per_task_rows(entries, results, reps=20, seed=0)
    path = tmp_path / "suite_costs.png"
    runner.plot_costs(entries, rows, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
