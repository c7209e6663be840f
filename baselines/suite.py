"""The task suite ``posc-suite-v0`` (:mod:`posc_env.evaluation.suite`): every policy on every task.

    python -m baselines.compare --suite               # 10 episodes per task -> runs/suite/
    python -m baselines.compare --suite --quick       # 2 episodes per task  -> runs/suite-quick/
    python -m baselines.compare --suite --out results # the same as the first, into results/

The policies are the benchmark's (:func:`baselines.entries.all_entries`: zero input, consensus,
the reference controller's variants, PPO and SAC from the shipped checkpoints, with and without
the positivity shield), each built once per layout (scenario, observation, reference, dt) on the
nominal plants and run on every task of that layout, as the benchmark's robustness section
does. The RL rows of a task whose observation layout is not bench-v0's read the checkpoints
trained on that task, ``checkpoints/<task>/<key>_s<seed>`` (``python -m train.tasks``; on the
task's own env config and disturbance, where bench-v0's train on d = 0 and d = |sin| mixed),
where they exist (:func:`baselines.entries.task_entries`). A policy that cannot be built for a
task is "n/a" there, with the reason: a state-feedback controller on a task that observes
outputs, the published gains on a random scenario, a checkpoint whose observation layout is not
the task's (``load_checkpoint`` refuses it), a learner left out of the task
(:data:`baselines.entries.LEFT_OUT`).

Scores (:mod:`posc_env.evaluation.suite`): the cost ratio ``J_anchor / J`` per episode, primary,
with IQM and stratified-bootstrap intervals; the zero-input-normalised score beside it; and,
where an entry is flagged as the oracle (``Entry.oracle``: a bound such as a centralised MPC),
every policy's share of the gap closed ``(J_anchor - J) / (J_anchor - J_oracle)``. Without an
oracle row that column says "no oracle" (no number is made up).

Writes ``suite.md`` (tasks, the aggregate table, the cost ratio per task, a table per task),
``suite.csv`` (one row per task and policy), ``suite.json`` (everything, every episode's J and
violations included; deterministic), ``performance_profiles.png`` (of the cost ratio),
``suite_costs.png`` (one panel per task: every policy's J on a log axis, IQM and 95 % interval)
and ``suite_timing.json`` (wall times) to ``--out``. With ``--out`` the committed ``results/``,
the README's and docs' generated blocks are rendered again from it
(:func:`baselines.report.write_blocks`). ``--quick`` runs 2 episodes per task and 200
bootstrap resamples instead of 10 and 2000; the tasks (horizons included) stay the same.
"""

from __future__ import annotations

import csv
import datetime
import json
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from baselines.entries import (
    LEFT_OUT,
    SHIPPED,
    Entry,
    all_entries,
    env_config,
    oracle_entry,
    own_folder,
    task_entries,
)
from baselines.evaluate import bench_env, run_episode, shielded
from baselines.report import (  # noqa: F401 (aggregate_table, NO_ORACLE: this module's API too)
    MACHINE_ARGS,
    NO_ORACLE,
    aggregate_table,
    check_outputs,
    checkpoint_records,
    checkpoint_table,
    ci_cell,
    fmt_csv,
    gap_cell,
    loadavg,
    write_blocks,
)
from baselines.report import RESULTS_DIR as RESULTS
from posc_env.envs import configs
from posc_env.errors import DesignError, ValidationError
from posc_env.evaluation import metrics
from posc_env.evaluation import suite as S
from posc_env.files import atomic_write, atomic_write_text, inside
from scripts import cli

#: Where the outputs go unless ``--out`` says otherwise (``runs/`` is not tracked by git).
DEFAULT_OUT = {False: "runs/suite", True: "runs/suite-quick"}
#: The anchor's row: the reference controller's sampled design with the task's feedback.
ANCHOR = "reference_{}_sampled"
#: Why an RL row is n/a (``load_checkpoint`` refused the task's layout; its message lists it).
RL_NA = (
    "the checkpoints were trained on bench-v0 (the paper's 8 agents, observation='state'); "
    "this task's observation layout differs, and load_checkpoint refuses it (train the task's "
    "own with `python -m train.tasks --task <task> --save-root checkpoints`)"
)
#: The cost-ratio thresholds of the performance profiles (1: the anchor).
TAUS = np.linspace(0.0, 2.0, 81)
#: The keys of the env config that decide a policy's layout (a policy is built once per layout).
LAYOUT_KEYS = ("scenario", "observation", "reference", "dt", "action_bound", "agent_names")


def layout_key(env: dict[str, Any]) -> tuple:
    return tuple(repr(env.get(k)) for k in LAYOUT_KEYS)


def build_policies(
    entries: list[Entry], env: dict[str, Any], task: str = ""
) -> dict[str, dict[int, Any] | str]:
    """Every entry's policies (group -> policy) on the nominal env of ``env``, or the reason it
    cannot act there (the error its constructor raised; for a learner :data:`LEFT_OUT` of
    ``task``, the reason it says)."""
    kwargs = dict(env)
    nominal = bench_env(kwargs.pop("disturbance"), kwargs)
    out: dict[str, dict[int, Any] | str] = {}
    for e in entries:
        if e.oracle:  # built on each episode's own env, in run_task
            out[e.key] = {0: e.build}
            continue
        groups = e.build if e.kind == "rl" else [(0, e.build)]
        left_out = LEFT_OUT.get(e.key.removesuffix("_shield"), {}).get(task)
        if e.kind == "rl" and left_out:
            out[e.key] = left_out
            continue
        try:
            out[e.key] = {g: build(nominal) for g, build in groups}
        except (ValidationError, DesignError) as exc:
            out[e.key] = RL_NA if e.kind == "rl" else str(exc).split("\n")[0]
    return out


def run_task(
    task: S.Task,
    entries: list[Entry],
    policies: dict[str, dict[int, Any] | str],
    episodes: int,
    bar: Any,
) -> dict[str, Any]:
    """Every applicable policy's episodes on ``task``: per policy, per run (group-major), J,
    violation flags, termination; then the scores against the task's anchors."""
    kwargs = configs.resolve(task.env)
    disturbance = kwargs.pop("disturbance")
    nominal = bench_env(disturbance, kwargs)
    anchor = ANCHOR.format(task.feedback)
    got = policies.get(anchor)
    if not isinstance(got, dict):
        why = f": {got}" if isinstance(got, str) else " (no such policy)"
        raise ValidationError(f"task {task.name}: the anchor {anchor} is not available{why}")
    raw: dict[str, dict[str, list]] = {}
    mpc: Any = None  # the oracle's policy, and the env it was built on
    mpc_on: Any = None
    for seed in task.seeds(episodes=episodes):
        plant = task.plant(nominal.scenario, seed)
        env = nominal if plant is nominal.scenario else bench_env(disturbance, kwargs, plant)
        for e in entries:
            pols = policies[e.key]
            if isinstance(pols, str):
                continue
            for g, pol in pols.items():
                if e.oracle:  # it models this episode's plant and reads its env's state
                    if mpc_on is not env:  # one QP per env (the nominal one serves all seeds)
                        mpc, mpc_on = pol(env), env
                    pol = mpc
                r, _ = run_episode(shielded(env) if e.shield else env, pol, seed)
                s = metrics.summary(r)
                rec = raw.setdefault(e.key, {"group": [], "seed": [], "J": [], "violated": []})
                rec["group"].append(g)
                rec["seed"].append(seed)
                rec["J"].append(s["int_e2_total"])
                rec["violated"].append(s["positivity"]["violating_steps"] > 0)
                rec.setdefault("violating_steps_pct", []).append(
                    100.0 * s["positivity"]["violation_rate"]
                )
                rec.setdefault("terminated", []).append(bool(r.terminated))
                bar.update(1)
    # group-major order: run (g, k) of every task is the same run
    for rec in raw.values():
        order = sorted(range(len(rec["J"])), key=lambda i: (rec["group"][i], rec["seed"][i]))
        for k, v in rec.items():
            rec[k] = [v[i] for i in order]
    oracle = next((e.key for e in entries if e.oracle and e.key in raw), None)
    score_episodes(task.name, raw, anchor, oracle)
    na = {k: v for k, v in policies.items() if isinstance(v, str)}
    return {"anchor": anchor, "oracle": oracle, "episodes": raw, "na": na}


def score_episodes(
    task: str, raw: dict[str, dict[str, list]], anchor: str, oracle: str | None
) -> None:
    """Every policy's per-episode scores on ``task``, in place: ``ratio`` (``J_anchor / J``),
    ``safe_ratio`` (0 on an episode with a violation), ``zero_score`` (``(J_zero - J) /
    (J_zero - J_anchor)``) and, with an ``oracle`` key, ``gap_closed``. Runs are group-major,
    so a policy with G groups (training seeds) meets the anchor's episodes G times.

    The oracle is the first entry flagged ``Entry.oracle`` that ran on the task; a bound that
    is not an entry (per-episode J computed elsewhere, on each episode's true plant, such as
    :func:`baselines.oracle.oracle_episode_costs`) enters as one more record of ``raw``
    (``group``, ``seed``, ``J``, ``violated``, ...) whose key is passed as ``oracle``."""
    j0, jr = raw["zero"]["J"], raw[anchor]["J"]
    jo = raw[oracle]["J"] if oracle is not None else None
    for key, rec in raw.items():
        n_groups = len(set(rec["group"]))
        where = f"task {task}, {key}"
        ratio = S.cost_ratios(rec["J"], jr * n_groups, where)
        rec["ratio"] = ratio.tolist()
        rec["safe_ratio"] = S.safe_scores(ratio, rec["violated"]).tolist()
        rec["zero_score"] = S.normalised_scores(rec["J"], j0 * n_groups, jr * n_groups, where)
        rec["zero_score"] = rec["zero_score"].tolist()
        if jo is not None:
            gap = S.gap_closed(rec["J"], jr * n_groups, jo * n_groups, where)
            rec["gap_closed"] = gap.tolist()


def evaluate_suite(
    entries: list[Entry],
    episodes: dict[str, int],
    progress: bool,
    ckpt_root: Path | None = None,
    seeds: int = 0,
) -> dict[str, Any]:
    """``run_task`` for every task (policies built once per layout). With ``ckpt_root``, the
    RL rows of a task read its own checkpoints ``ckpt_root/<task>/`` where they exist
    (:func:`baselines.entries.task_entries`); each task's result says which folder each RL
    row read (``"checkpoints"``)."""
    from tqdm.auto import tqdm

    built: dict[tuple, dict[str, Any]] = {}
    results = {}
    n_runs = sum(episodes[t.name] for t in S.tasks()) * sum(
        len(e.build) if e.kind == "rl" else 1 for e in entries
    )
    with tqdm(total=n_runs, desc="suite episodes", disable=not progress) as bar:
        for t in S.tasks():
            env = configs.resolve(t.env)
            own: dict[str, str] = {}
            if ckpt_root is not None:
                task_ents, own = task_entries(entries, ckpt_root, seeds, t.name, env)
            else:
                task_ents = entries
            mine = own_folder(own, ckpt_root) if ckpt_root is not None else None
            key = (*layout_key(t.env), t.name if mine else "")
            if key not in built:
                built[key] = build_policies(task_ents, env, t.name)
            results[t.name] = run_task(t, task_ents, built[key], episodes[t.name], bar)
            results[t.name]["checkpoints"] = own
            skipped = sum(len(e.build) if e.kind == "rl" else 1 for e in entries)
            skipped -= sum(len(v) for v in built[key].values() if isinstance(v, dict))
            bar.update(skipped * episodes[t.name])
    return results


# --- statistics -----------------------------------------------------------------------------------


def per_task_rows(
    entries: list[Entry], results: dict[str, Any], reps: int, seed: int
) -> list[dict[str, Any]]:
    rows = []
    for ti, t in enumerate(S.tasks()):
        res = results[t.name]
        for pi, e in enumerate(entries):
            row: dict[str, Any] = {"task": t.name, "policy": e.key, "label": e.label}
            rec = res["episodes"].get(e.key)
            if rec is None:
                row.update(status="n/a", reason=res["na"].get(e.key, ""))
                rows.append(row)
                continue
            base = seed + 1000 * ti + 10 * pi

            def est(field: str, k: int, rec: dict[str, list] = rec, base: int = base) -> Any:
                return S.aggregate(np.array(rec[field], dtype=float)[:, None], reps, base + k)

            ratio, safe, zero = est("ratio", 0), est("safe_ratio", 1), est("zero_score", 2)
            j = est("J", 3)
            row.update(
                status="ok",
                anchor=e.key == res["anchor"],
                oracle=e.key == res.get("oracle"),
                n_runs=len(rec["J"]),
                J=float(np.mean(rec["J"])),
                J_median=float(np.median(rec["J"])),
                **_est("J_iqm", j["iqm"]),
                **_est("ratio_iqm", ratio["iqm"]),
                **_est("ratio", ratio["mean"]),
                **_est("safe_ratio_iqm", safe["iqm"]),
                **_est("zero_score", zero["mean"]),
                zero_score_iqm=zero["iqm"].value,
                violating_episodes_pct=100.0 * float(np.mean(rec["violated"])),
                violating_steps_pct=float(np.mean(rec["violating_steps_pct"])),
                terminated_episodes=int(np.sum(rec["terminated"])),
            )
            if "gap_closed" in rec:
                row.update(**_est("gap_closed_iqm", est("gap_closed", 4)["iqm"]))
            rows.append(row)
    return rows


def _est(key: str, e: S.Estimate) -> dict[str, float]:
    return {key: e.value, key + "_lo": e.lo, key + "_hi": e.hi}


def task_sets(results: dict[str, Any], entries: list[Entry]) -> list[tuple[str, list]]:
    """The aggregate's task sets: all tasks; the tasks where every policy applies (if fewer)."""
    names = [t.name for t in S.tasks()]
    everyone = [n for n in names if all(e.key in results[n]["episodes"] for e in entries)]
    sets = [(f"all {len(names)} tasks", names)]
    if everyone and len(everyone) < len(names):
        sets.append((f"the {len(everyone)} tasks where every policy applies", everyone))
    return sets


def score_matrix(results: dict[str, Any], key: str, tasks: list[str], field: str) -> np.ndarray:
    """``(runs, tasks)`` scores of policy ``key`` (``"anchor"``: each task's anchor)."""
    cols = []
    for n in tasks:
        k = results[n]["anchor"] if key == "anchor" else key
        cols.append(results[n]["episodes"][k][field])
    if len({len(c) for c in cols}) != 1:
        raise ValidationError(
            f"{key}: the tasks {tasks} have different numbers of runs; give every task the same "
            "number of episodes (--episodes)"
        )
    return np.array(cols, dtype=float).T


def applies(results: dict[str, Any], key: str, tasks: list[str]) -> bool:
    return key == "anchor" or all(key in results[n]["episodes"] for n in tasks)


def aggregate_rows(
    entries: list[Entry], results: dict[str, Any], reps: int, seed: int
) -> list[dict[str, Any]]:
    rows = []
    keys = [
        ("anchor", "reference, anchor (certified, best feedback)"),
        *[(e.key, e.label) for e in entries],
    ]
    for si, (set_name, tasks) in enumerate(task_sets(results, entries)):
        for pi, (key, label) in enumerate(keys):
            if not applies(results, key, tasks):
                continue
            m = score_matrix(results, key, tasks, "ratio")
            ms = score_matrix(results, key, tasks, "safe_ratio")
            mz = score_matrix(results, key, tasks, "zero_score")
            est = S.aggregate(m, reps, seed + 100 * si + pi)
            est_safe = S.aggregate(ms, reps, seed + 100 * si + pi + 50)
            est_zero = S.aggregate(mz, reps, seed + 100 * si + pi + 70)
            gap = {}
            if has_field(results, key, tasks, "gap_closed"):
                mg = score_matrix(results, key, tasks, "gap_closed")
                gap = _est(
                    "gap_closed_iqm", S.aggregate(mg, reps, seed + 100 * si + pi + 90)["iqm"]
                )
            viol = [
                v
                for n in tasks
                for v in results[n]["episodes"][results[n]["anchor"] if key == "anchor" else key][
                    "violated"
                ]
            ]
            rows.append(
                {
                    "task_set": set_name,
                    "tasks": tasks,
                    "policy": key,
                    "label": label,
                    "runs_per_task": m.shape[0],
                    **_est("iqm", est["iqm"]),
                    **_est("mean", est["mean"]),
                    **_est("safe_iqm", est_safe["iqm"]),
                    **_est("safe_mean", est_safe["mean"]),
                    **_est("zero_iqm", est_zero["iqm"]),
                    **gap,
                    "violating_episodes_pct": 100.0 * float(np.mean(viol)),
                }
            )
    return rows


def has_field(results: dict[str, Any], key: str, tasks: list[str], field: str) -> bool:
    """Whether policy ``key`` has per-episode ``field`` on every task of ``tasks``."""
    return all(
        field in results[n]["episodes"][results[n]["anchor"] if key == "anchor" else key]
        for n in tasks
    )


def has_oracle(results: dict[str, Any]) -> bool:
    """Whether any task has an oracle row (the gap-closed columns appear only then)."""
    return any(r.get("oracle") for r in results.values())


# --- output ---------------------------------------------------------------------------------------


def tasks_table(episodes: dict[str, int]) -> str:
    out = [
        "| task | env config | scenario | observation | disturbance | plants | positivity | dt "
        "| steps | episodes | env seeds | anchor |",
        "|---|---|---|---|---|---|---|---:|---:|---:|---|---|",
    ]
    for t in S.tasks():
        env, n = t.env, episodes[t.name]
        plants = f"perturbed ±{100 * t.rel:g} %" if t.rel else "nominal"
        d = (
            json.dumps(env["disturbance"])
            if isinstance(env["disturbance"], dict)
            else env["disturbance"]
        )
        out.append(
            f"| {t.name} | `{t.config}` | {env['scenario']} | {env['observation']} | `{d}` | "
            f"{plants} | {env['positivity']} | {env['dt']:g} | {env['max_cycles']} | {n} | "
            f"{t.seed} ... {t.seed + n - 1} | {ANCHOR.format(t.feedback)} |"
        )
    return "\n".join(out) + "\n"


def matrix_table(entries: list[Entry], rows: list[dict[str, Any]]) -> str:
    names = [t.name for t in S.tasks()]
    by = {(r["task"], r["policy"]): r for r in rows}
    out = ["| policy | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for e in entries:
        cells = []
        for n in names:
            r = by[(n, e.key)]
            cells.append(S.fmt(r["ratio_iqm"]) if r["status"] == "ok" else "n/a")
        out.append(f"| {e.label} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def na_list(entries: list[Entry], rows: list[dict[str, Any]]) -> str:
    labels = {e.key: e.label for e in entries}
    tasks: dict[tuple[str, str], list[str]] = {}
    for r in rows:
        if r["status"] == "n/a":
            tasks.setdefault((r["policy"], r["reason"]), []).append(r["task"])
    groups: dict[tuple[str, tuple[str, ...]], list[str]] = {}
    for (key, why), ts in tasks.items():
        groups.setdefault((why, tuple(ts)), []).append(labels[key])
    return "".join(
        f"- {'; '.join(ps)} on {', '.join(ts)}: {why}\n" for (why, ts), ps in groups.items()
    )


def task_table(rows: list[dict[str, Any]], task: str, oracle: bool = False) -> str:
    """One task's rows as Markdown; ``oracle``: with the gap-closed column (cells say
    "no oracle" where the task has none)."""
    gap_head, gap_rule = (" gap closed IQM [95% CI] |", "---:|") if oracle else ("", "")
    out = [
        "| policy | mean ∫‖e‖² dt | median ∫‖e‖² dt | J_anchor/J IQM [95% CI] "
        "| J_anchor/J mean [95% CI] | safe J_anchor/J IQM [95% CI] | zero-normalised mean "
        f"[95% CI] |{gap_head} episodes with a violation % | violating steps % "
        "| terminated episodes |",
        "|---|---:|---:|---:|---:|---:|---:|" + gap_rule + "---:|---:|---:|",
    ]
    for r in rows:
        if r["task"] != task or r["status"] != "ok":
            continue
        label = (
            r["label"]
            + (" (anchor)" if r["anchor"] else "")
            + (" (oracle)" if r.get("oracle") else "")
        )
        gap = f" {gap_cell(r, 'gap_closed_iqm')} |" if oracle else ""
        out.append(
            f"| {label} | {r['J']:.4g} | {r['J_median']:.4g} | {ci_cell(r, 'ratio_iqm')} | "
            f"{ci_cell(r, 'ratio')} | {ci_cell(r, 'safe_ratio_iqm')} | "
            f"{ci_cell(r, 'zero_score')} |{gap} "
            f"{r['violating_episodes_pct']:.3g} | {r['violating_steps_pct']:.3g} | "
            f"{r['terminated_episodes']}/{r['n_runs']} |"
        )
    return "\n".join(out) + "\n"


CSV_KEYS = [
    "task", "policy", "label", "status", "anchor", "oracle", "n_runs", "J", "J_median",
    "J_iqm", "J_iqm_lo", "J_iqm_hi", "ratio_iqm", "ratio_iqm_lo", "ratio_iqm_hi", "ratio",
    "ratio_lo", "ratio_hi", "safe_ratio_iqm", "safe_ratio_iqm_lo", "safe_ratio_iqm_hi",
    "zero_score", "zero_score_lo", "zero_score_hi", "zero_score_iqm", "gap_closed_iqm",
    "gap_closed_iqm_lo", "gap_closed_iqm_hi", "violating_episodes_pct", "violating_steps_pct",
    "terminated_episodes", "reason",
]  # fmt: skip


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    with atomic_write(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_KEYS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt_csv(r.get(k, "")) for k in CSV_KEYS})


def plot_profiles(
    entries: list[Entry], results: dict[str, Any], path: Path, reps: int, seed: int
) -> None:
    """rliable's performance profiles of the cost ratio ``J_anchor / J``, one panel per task
    set: the fraction of runs whose ratio exceeds each τ (1: the anchor)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    sets = task_sets(results, entries)
    fig, axes = plt.subplots(1, len(sets), figsize=(7.5 * len(sets), 4.8), squeeze=False)
    keys = [("anchor", "reference, anchor"), *[(e.key, e.label) for e in entries]]
    for si, (ax, (set_name, tasks)) in enumerate(zip(axes[0], sets, strict=True)):
        prof, band = {}, {}
        for pi, (key, label) in enumerate(keys):
            if not applies(results, key, tasks):
                continue
            m = score_matrix(results, key, tasks, "ratio")
            prof[label], band[label] = S.profile(m, TAUS, reps, seed + 100 * si + pi)
        plot_utils.plot_performance_profiles(
            prof, TAUS, band, ax=ax, xlabel="cost ratio τ (J_anchor / J)"
        )
        ax.set_title(f"{S.SUITE}: {set_name}", fontsize=10)
        ax.axvline(1.0, color="k", lw=0.8, ls=":")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    cli.save_figure(fig, path, dpi=100)
    plt.close(fig)


#: Colours of the cost figure's rows by kind (the anchor and the oracle stand out).
KIND_COLOURS = {"oracle": "tab:purple", "anchor": "k", "heuristic": "tab:gray",
                "reference": "tab:blue", "rl": "tab:orange"}  # fmt: skip


def plot_costs(entries: list[Entry], rows: list[dict[str, Any]], path: Path) -> None:
    """One panel per task: every policy's ``J = ∫‖e‖² dt`` on a log axis, the IQM over its
    runs with the 95 % stratified-bootstrap interval (``J_iqm``) and the median as a tick; the
    same policies in the same order on every panel ("n/a" where a policy does not apply)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r["task"], r["policy"]): r for r in rows}
    tasks = S.tasks()
    ncols = 3
    nrows = -(-len(tasks) // ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(6.2 * ncols, 0.26 * len(entries) * nrows + 1.5), squeeze=False
    )
    ys = np.arange(len(entries))[::-1]
    for ax, t in zip(axes.flat, tasks, strict=False):
        for y, e in zip(ys, entries, strict=True):
            r = by[(t.name, e.key)]
            if r["status"] != "ok":
                ax.text(0.01, y, "n/a", transform=ax.get_yaxis_transform(), va="center",
                        fontsize=6, color="0.5")  # fmt: skip
                continue
            kind = "oracle" if r.get("oracle") else "anchor" if r["anchor"] else e.kind
            colour = KIND_COLOURS.get(kind, "tab:green")
            x, lo, hi = r["J_iqm"], r["J_iqm_lo"], r["J_iqm_hi"]
            ax.errorbar(x, y, xerr=[[x - lo], [hi - x]], fmt="o", ms=3.5, color=colour,
                        capsize=2, lw=1)  # fmt: skip
            ax.plot(r["J_median"], y, "|", color=colour, ms=7)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yticks(ys)
        ax.set_yticklabels([e.label for e in entries] if ax in axes[:, 0] else [], fontsize=6.5)
        ax.set_ylim(-0.7, len(entries) - 0.3)
        ax.set_title(f"{t.name}: {t.description}", fontsize=8)
        ax.grid(True, axis="x", which="major", lw=0.4, alpha=0.5)
        ax.tick_params(axis="x", labelsize=7)
        if ax in axes[-1]:
            ax.set_xlabel("J = ∫‖e‖² dt (IQM, 95 % CI; tick: median)", fontsize=7)
    for ax in list(axes.flat)[len(tasks) :]:
        ax.set_visible(False)
    fig.suptitle(f"{S.SUITE}: cost per task (log axis)", fontsize=10)
    fig.tight_layout()
    cli.save_figure(fig, path, dpi=100)
    plt.close(fig)


def markdown(
    args: Any,
    entries: list[Entry],
    rows: list[dict[str, Any]],
    agg: list[dict[str, Any]],
    episodes: dict[str, int],
    reps: int,
    own: dict[str, str] | None = None,
) -> str:
    """suite.md; ``own`` maps each task whose RL rows read checkpoints trained on it to that
    folder."""
    oracle = any(r.get("oracle") for r in rows)
    trained_on = (
        "; on "
        + ", ".join(own)
        + " from checkpoints trained on that task (`"
        + "`, `".join(own.values())
        + "`; `python -m train.tasks`: the same learners and "
        "settings on the task's env config, what it observes included)"
        if own
        else ""
    )
    gap = (
        "Share of the gap closed, (J_anchor − J) / (J_anchor − J_oracle) per episode (0 the "
        "anchor, 1 the oracle), where the task has an oracle row."
        if oracle
        else "Share of the gap closed to an oracle: no oracle row in this run (the column "
        "appears when an entry is flagged as the oracle)."
    )
    md = [
        f"# {S.SUITE}: cost ratios against the certified anchor",
        "",
        f"Every policy of the benchmark on the {len(S.tasks())} tasks of `{S.SUITE}` "
        "(`posc_env.evaluation.suite`); RL rows from the checkpoints in "
        f"`{args.checkpoints or SHIPPED}`{trained_on}, {args.train_seeds} training seeds each. "
        "Score of an episode: the cost ratio J_anchor / J, J = ∫‖e‖² dt summed over agents "
        "and J_anchor the anchor's on the same episode (same seed, same plants): 1 is the "
        "anchor, above 1 beats it (2: half its cost), 0.5 costs twice as much. The anchor is "
        "the reference controller's sampled design (`design(scenario, feedback, dt=0.4)`, "
        "positive by certificate at the task's dt) with state feedback where the task "
        "observes states, output feedback where it observes outputs. Secondary: the "
        "zero-normalised score (J_zero − J) / (J_zero − J_anchor) (0 zero input, 1 the "
        f"anchor). {gap} Violations are reported beside the score, never in it; the *safe* "
        "ratio counts an episode with any violation (a state component below −1e-9 at any "
        "step) as a failure, ratio 0. Intervals: 95 % stratified bootstrap over runs within "
        f"each task (rliable, {reps} resamples), a run being one episode of one training "
        "seed. On paper-terminate an episode that ends early integrates J over a shorter "
        "horizon, so its raw ratio flatters it: read the safe ratio there.",
        "",
        "## Aggregate",
        "",
        "IQM and mean over all (task, run) cost ratios J_anchor / J of the task set, the "
        "zero-normalised score's IQM beside them.",
        "",
        "<!-- suite-aggregate:start -->",
        aggregate_table(agg, oracle).rstrip("\n"),
        "<!-- suite-aggregate:end -->",
        "",
        "![performance profiles](performance_profiles.png)",
        "",
        "![cost per task, log axis](suite_costs.png)",
        "",
        "## Tasks",
        "",
        tasks_table(episodes),
        "## Cost ratio J_anchor / J per task (IQM)",
        "",
        matrix_table(entries, rows),
        "Not applicable (n/a):",
        "",
        na_list(entries, rows),
        "## Per task",
        "",
    ]
    for t in S.tasks():
        md += [f"### {t.name}: {t.description}", "", task_table(rows, t.name, oracle)]
    for task, folder in (own or {}).items():
        names = sorted(p.parent.name for p in Path(folder).glob("*/config.json"))
        md += [
            f"### Checkpoints trained on {task}",
            "",
            f"`{folder}/`, by `python -m train.tasks --task {task}` (each run's own command):",
            "",
            *checkpoint_table(checkpoint_records(Path(folder), names)),
            "",
        ]
    return "\n".join(md)


def run(args: Any, quick: bool) -> dict[str, Any]:
    """The suite of ``args`` (:class:`baselines.compare.Args`); writes the files, returns the
    report."""
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    out = Path(args.out)
    ckpt_root = Path(args.checkpoints) if args.checkpoints else Path(SHIPPED)
    entries, notes = all_entries(ckpt_root, args.train_seeds, env_config("paper"), published=True)
    if args.oracle:
        entries.append(oracle_entry())
    episodes = {t.name: args.episodes or t.n_episodes(quick) for t in S.tasks()}
    reps = args.bootstrap
    results = evaluate_suite(entries, episodes, args.progress_bar, ckpt_root, args.train_seeds)
    t_eval = time.perf_counter() - t0
    rows = per_task_rows(entries, results, reps, args.ci_seed)
    agg = aggregate_rows(entries, results, reps, args.ci_seed)
    out.mkdir(parents=True, exist_ok=True)
    if args.plots:
        plot_profiles(entries, results, inside(out, "performance_profiles.png"), reps, args.ci_seed)
        plot_costs(entries, rows, inside(out, "suite_costs.png"))
    folders = {t.name: own_folder(results[t.name]["checkpoints"], ckpt_root) for t in S.tasks()}
    own = {task: folder for task, folder in folders.items() if folder}
    md = markdown(args, entries, rows, agg, episodes, reps, own)
    atomic_write_text(inside(out, "suite.md"), md + "".join(f"\nNote: {n}\n" for n in notes))
    write_csv(rows, inside(out, "suite.csv"))
    recorded = {k: v for k, v in asdict(args).items() if k not in MACHINE_ARGS}
    report = {
        "suite": S.SUITE,
        "args": {**recorded, "quick": quick, "checkpoints": str(ckpt_root)},
        "tasks": [
            {
                "name": t.name,
                "config": t.config,
                "env": t.env,
                "rel": t.rel,
                "seeds": t.seeds(episodes=episodes[t.name]),
                "anchor": results[t.name]["anchor"],
                "oracle": results[t.name]["oracle"],
                "checkpoints": results[t.name].get("checkpoints", {}),
            }
            for t in S.tasks()
        ],
        "policies": {e.key: e.label for e in entries},
        "aggregate": agg,
        "per_task": rows,
        "episodes": {n: r["episodes"] for n, r in results.items()},
        "notes": notes,
    }
    atomic_write_text(inside(out, "suite.json"), json.dumps(report, indent=1) + "\n")
    wall = time.perf_counter() - t0
    timing = {
        "started": started,
        "total_s": round(wall, 2),
        "evaluation_s": round(t_eval, 2),
        "loadavg_start": loadavg(),
        "cpu_count": os.cpu_count(),
    }
    atomic_write_text(inside(out, "suite_timing.json"), json.dumps(timing, indent=1) + "\n")
    report["timing"] = timing
    print(aggregate_table(agg))
    print(f"wrote {out}/suite.md, .csv, .json, performance_profiles.png and suite_costs.png "
          f"in {wall:.0f} s")  # fmt: skip
    if out.resolve() == RESULTS.resolve():
        for changed in write_blocks():
            print(f"rendered the generated blocks of {changed} from {out}")
    return report


def main(args: Any, argv: list[str]) -> dict[str, Any]:
    """``python -m baselines.compare --suite [--quick]``: ``args`` as compare parsed (and
    checked) them."""
    quick = bool(args.quick)
    if not cli.given(argv, "episodes"):
        args.episodes = 0  # each task's own count
    if quick and not cli.given(argv, "bootstrap"):
        args.bootstrap = 200
    if not args.out:
        args.out = DEFAULT_OUT[quick]
    if args.retrain:
        raise ValidationError(
            "--suite evaluates the shipped (or --checkpoints) checkpoints; "
            "train them first with --retrain without --suite"
        )
    check_outputs(args)
    return run(args, quick)
