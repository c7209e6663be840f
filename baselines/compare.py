"""Benchmark every policy on the same seeded episodes, with and without the disturbance.

    python -m baselines.compare               # shipped checkpoints/, 20 episodes -> runs/compare/
    python -m baselines.compare --out results # the same, into the tracked results/ folder
    python -m baselines.compare --retrain     # train 3 seeds of PPO and SAC afresh first
    python -m baselines.compare --quick       # the pipeline on a tiny budget -> runs/compare-quick/
    python -m baselines.compare --suite       # the task suite posc-suite-v0 -> runs/suite/
                                              # (--quick: runs/suite-quick/; baselines.suite)

Policies: zero input, local proportional consensus (:mod:`posc_env.policies`), the reference
controller (:class:`posc_env.policies.reference.ReferencePolicy`: output and state feedback,
designed
and published gains), and PPO and SAC (parameter sharing, several training seeds each), and the
same PPO and SAC policies inside the positivity shield
(:func:`posc_env.safety.positivity_shield`), with a table of what the shield cost.

Robustness: every policy, built once on the nominal model (the reference designed on it, its
observer running it), is run on perturbed plants (:func:`posc_env.scenarios.perturb`,
``rel = 0.1`` and ``0.3``); episode k uses the plants of ``perturb(paper, rel, seed=eval_seed + k)``
and the env seed ``eval_seed + k``, so every policy meets the same plants and initial states.

Episode k of every policy starts from the env's seed ``eval_seed + k``: the same initial state
and switching schedule for every policy, run twice -- with ``d = 0`` and with
``d = |sin(0.01 t)|`` -- so the pair gives the empirical L2 gain
``sqrt(∫||e_d - e_0||^2 / ∫||d||^2)`` (worst agent; see
:func:`posc_env.evaluation.metrics.l2_gain`).
All runs use the benchmark env config ``"bench-v0"`` of :mod:`posc_env.envs.configs` (dt = 0.4 s,
250 steps), on the paper's scenario or the one ``--scenario`` names.

Writes ``benchmark.md``, ``benchmark.csv``, ``benchmark.json`` (deterministic: the same
checkpoints and arguments give the same files), ``timing.json`` (wall times, date, load),
``learning_curves.png`` and ``trajectories.png`` to ``--out`` and prints the tables. Means carry
95% percentile-bootstrap intervals (seeded): over episodes, and for the RL rows over training
seeds first and then episodes within each drawn seed, so seed-to-seed spread widens the interval.

The RL checkpoints are ``checkpoints/<algo>_s<seed>`` as shipped; ``--retrain`` and ``--quick``
train them afresh by running ``python -m train.ppo`` / ``train.sac`` (from the repository root),
into ``<out>/checkpoints`` and a temporary folder respectively.

Every option is checked before anything runs (one line, exit status 2), ``--out`` included: a
folder that cannot be written is refused before the run, not after it. Every file is written
atomically (a kill or a full disk leaves the previous file, never a truncated one). The training
runs are child process groups that end with this process (:class:`scripts.cli.Children`):
SIGINT (``interrupted``, exit 130), SIGTERM (``terminated``, exit 143) and this process's death
end them, and the temporary folder of ``--quick`` is removed.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

import posc_env

# The rows, the episodes and the helpers shared with baselines.suite live in baselines.entries,
# baselines.evaluate and baselines.report; every name below stays importable from here too.
from baselines.entries import (  # noqa: F401
    CONFIG,
    LEARNERS,
    MARL_QUICK,
    SHIPPED,
    Entry,
    Learner,
    all_entries,
    env_config,
    reference_entries,
    rl_entries,
    run_training,
    same_env,
    sampled_design,
)
from baselines.evaluate import (  # noqa: F401
    DISTURBANCES,
    ROBUST_RELS,
    bench_env,
    episode_scores,
    evaluate,
    evaluate_robust,
    nominal_policies,
    run_episode,
    shielded,
)
from baselines.report import (
    MACHINE_ARGS,
    RESULTS_DIR,
    check_outputs,
    checkpoint_records,
    checkpoint_table,
    fmt_csv,
    loadavg,
    write_blocks,
)
from posc_env.envs import configs
from posc_env.evaluation import metrics
from posc_env.files import atomic_write, atomic_write_text, inside
from scripts import cli

PROG = "python -m baselines.compare"
REPO = Path(__file__).resolve().parent.parent
D_LABEL = {"none": "d = 0", "abs_sin": "d = |sin(0.01 t)|"}
#: Where the outputs go unless ``--out`` says otherwise (``runs/`` is not tracked by git).
DEFAULT_OUT = {False: "runs/compare", True: "runs/compare-quick"}


@dataclass
class Args:
    episodes: int = 20
    """evaluation episodes per policy (per training seed for the RL rows; 3 with --quick)"""
    robust_episodes: int = 10
    """episodes per plant perturbation level in the robustness section (each its own plants;
    at most --episodes): half the nominal count keeps the main job within 5 minutes"""
    train_seeds: int = 3
    """training seeds per RL algorithm (checkpoints <algo>_s0 ... _s<n-1>)"""
    eval_seed: int = 10_000
    """episode k resets the env with seed eval_seed + k (disjoint from training seeds)"""
    scenario: str = "paper"
    """'paper' or the path of a YAML/JSON scenario file (posc_env.scenarios.io.load); the
    checkpoints
    must have been trained on it (python -m train.ppo --scenario FILE)"""
    checkpoints: str = ""
    """folder with the <algo>_s<seed> checkpoint folders (default: the shipped checkpoints/;
    with --retrain <out>/checkpoints, with --quick a temporary folder, both trained afresh)"""
    out: str = ""
    """where the tables and plots go (default: runs/compare, runs/compare-quick with --quick;
    pass --out results to update the tracked results/ folder, and with it the README's and
    docs' generated blocks)"""
    retrain: bool = False
    """train the RL checkpoints afresh (python -m train.ppo / train.sac defaults) first"""
    quick: bool = False
    """tiny budget: train tiny models, 3 episodes, 200 bootstrap resamples (a smoke run)"""
    suite: bool = False
    """run the task suite posc-suite-v0 instead (baselines.suite: every policy on every task,
    cost ratios J_anchor / J against the certified anchor; with --quick 2 episodes per task,
    shipped checkpoints)"""
    oracle: bool = True
    """with --suite, also the optimal-control bound: the centralised MPC on each episode's true
    plant, state and disturbance (baselines.entries.oracle_entry; most of the suite's time)"""
    bootstrap: int = 2000
    """bootstrap resamples for the confidence intervals (200 with --quick)"""
    ci_seed: int = 0
    """seed of the bootstrap"""
    plots: bool = True
    """draw learning_curves.png and trajectories.png (needs matplotlib)"""
    progress_bar: bool = True
    """show a progress bar"""
    blas_threads: str = "1"
    """BLAS threads of numpy/scipy ('default': the libraries' choice; set by re-running the
    command with OPENBLAS_NUM_THREADS, OMP_NUM_THREADS and MKL_NUM_THREADS)"""


#: The argparse type of each option (:mod:`scripts.cli`'s types).
CHECKS = {
    "episodes": cli.positive_int,
    "robust_episodes": cli.positive_int,
    "train_seeds": cli.integer(1, 100),
    "eval_seed": cli.seed,
    "bootstrap": cli.positive_int,
    "ci_seed": cli.seed,
    "blas_threads": cli.blas_threads,
}


# --- the reference rows' certificates (the rows: baselines.entries) ----------------------------


def certificate_table(entries: list[Entry], env_cfg: dict[str, Any]) -> str:
    """Each reference row: positive by the exact sampled certificate at the env's dt, and the
    adversarial starts ``x(0) = e_k`` on every agent, ``xi(0) = 0``, ``w(0) = 0``, d = 0.

    Columns: certificate (yes/no), smallest state over all starts and steps, violating
    agent-steps (violation above the env's ``positivity_tol``) in percent.
    """
    env = bench_env("none", env_cfg)
    dt = env.dt
    lines = [
        f"| policy | positive by certificate at dt = {dt:g} | certified L2 gain (loop) "
        "| adversarial starts: min state | violating agent-steps [%] |",
        "|---|---|---|---:|---:|",
    ]
    for e in entries:
        if e.kind != "reference":
            continue
        pol = e.build(env)
        worst, bad, total = np.inf, 0, 0
        n_max = max(a.n for a in env.scenario.agents)
        for k in range(n_max):
            x0 = {a.name: np.eye(a.n)[k] if k < a.n else np.zeros(a.n) for a in env.scenario.agents}
            w0 = {a.name: np.zeros(env.scenario.pattern.n0) for a in env.scenario.agents}
            obs, _ = env.reset(seed=0, options={"x0": x0, "w0": w0})
            pol.reset()
            while env.agents:
                obs, _, _, _, infos = env.step(pol(obs))
                v = [infos[a]["positivity_violation"] for a in env.possible_agents]
                bad += sum(x > env.positivity_tol for x in v)
                total += len(v)
                low = min(float(env.agent_state(a).min()) for a in env.possible_agents)
                worst = min(worst, low)
        cert = "no" if pol.uncertified else "yes"
        info = pol.design.info
        loop = "sampled, z = 1" if info.get("discretisation") == "sampled" else "continuous-time"
        gain = f"{max(info['l2_gain'].values()):.3g} ({loop})" if info.get("l2_gain") else "-"
        lines.append(
            f"| {e.label} | {cert} | {gain} | {worst:.3g} | {100.0 * bad / max(total, 1):.3g} |"
        )
    return "\n".join(lines)


# --- training -----------------------------------------------------------------------------------


def train_all(
    root: Path,
    seeds: int,
    quick: bool,
    progress: bool,
    scenario: str = "paper",
    kids: cli.Children | None = None,
) -> dict[str, float]:
    """Train ``seeds`` seeds of every :data:`LEARNERS` entry into ``root`` (one at a time) by
    running its script (``python -m train.ppo`` ...) from the repository root; wall time per
    run. Each run is a child process group of ``kids`` (a :class:`scripts.cli.Children` of its
    own by default), so it ends with this process."""
    if kids is None:
        with cli.Children() as own:
            return train_all(root, seeds, quick, progress, scenario, own)
    walls = {}
    for learner in LEARNERS:
        for s in range(seeds):
            folder = inside(root, f"{learner.key}_s{s}")
            cmd = learner.command(s)
            spec = scenario if scenario == "paper" else str(Path(scenario).resolve())
            cmd += ["--save-dir", str(folder), "--scenario", spec]
            cmd += ["--progress-bar", str(progress and not quick).lower()]
            if quick:
                cmd += [*learner.quick, "--tensorboard", "false"]
            walls[f"{learner.key}_s{s}"] = run_training(kids, cmd, folder, REPO, capture=quick)
    return walls


# --- statistics -----------------------------------------------------------------------------------


def bootstrap_ci(
    groups: list[np.ndarray], n: int, rng: np.random.Generator
) -> tuple[float, float, float]:
    """Mean and 95% percentile-bootstrap interval; two-level when there are several groups."""
    allv = np.concatenate(groups)
    mean = float(allv.mean())
    if len(allv) < 2:
        return mean, mean, mean
    if len(groups) == 1:
        v = groups[0]
        idx = rng.integers(0, len(v), size=(n, len(v)))
        stats = v[idx].mean(axis=1)
    else:  # resample the groups (training seeds), then the episodes within each pick
        G = len(groups)
        pick = rng.integers(0, G, size=(n, G))
        sizes = {len(g) for g in groups}
        if len(sizes) == 1:  # equal groups (the benchmark's): all resamples in one draw
            L = sizes.pop()
            within = rng.integers(0, L, size=(n, G, L))
            stats = np.stack(groups)[pick[:, :, None], within].mean(axis=(1, 2))
        else:
            stats = np.empty(n)
            for b in range(n):
                parts = [
                    groups[g][rng.integers(0, len(groups[g]), len(groups[g]))] for g in pick[b]
                ]
                stats[b] = np.concatenate(parts).mean()
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return mean, float(lo), float(hi)


#: key, header, format, statistic: one per posc_env.evaluation.metrics.EPISODE_METRICS entry
COLUMNS = [(m.key, m.header, m.fmt, m.statistic) for m in metrics.EPISODE_METRICS]
L2_COLUMNS = [
    ("l2_gain", "L2 gain", "{:.3g}", "mean"),
    ("l2_gain_max", "L2 gain (max)", "{:.3g}", "max"),
]
#: Last in every table: the typical episode, which a few diverging ones cannot move (perturbed
#: plants at rel = 0.3 put means at 1e30).
MEDIAN_COLUMNS = [("ise_median", "median ∫‖e‖² dt", "{:.4g}", "median")]
SOURCE = {"l2_gain_max": "l2_gain", "ise_median": "ise"}  # column -> episode score it reads


def table_columns(disturbance: str) -> list[tuple[str, str, str, str]]:
    """The columns of one disturbance's table."""
    return COLUMNS + (L2_COLUMNS if disturbance == "abs_sin" else []) + MEDIAN_COLUMNS


def aggregate(entries: list[Entry], scores: dict[str, Any], n_boot: int, seed: int) -> list[dict]:
    rows = []
    for ri, e in enumerate(entries):
        for di, d in enumerate(DISTURBANCES):
            cols = table_columns(d)
            row: dict[str, Any] = {"policy": e.key, "label": e.label, "disturbance": d}
            groups = scores[e.key]
            row["n_seeds"] = len(groups)
            row["n_episodes"] = sum(len(v) for v in groups.values())
            for ci, (key, _, _, stat) in enumerate(cols):
                src = SOURCE.get(key, key)
                vals = [np.array([ep[d][src] for ep in eps]) for eps in groups.values()]
                if stat == "mean":
                    rng = np.random.default_rng([seed, ri, di, ci])
                    m, lo, hi = bootstrap_ci(vals, n_boot, rng)
                    row[key], row[key + "_lo"], row[key + "_hi"] = m, lo, hi
                elif stat == "median":
                    row[key] = float(np.median(np.concatenate(vals)))
                elif stat == "min":
                    row[key] = float(np.concatenate(vals).min())
                else:
                    row[key] = float(np.concatenate(vals).max())
            if e.kind == "rl":
                row["per_seed_ise"] = {
                    str(g): float(np.mean([ep[d]["ise"] for ep in eps]))
                    for g, eps in groups.items()
                }
            rows.append(row)
    return rows


# --- output ---------------------------------------------------------------------------------------


def _cell(row: dict, key: str, fmt: str) -> str:
    if key + "_lo" in row:
        lo, hi = fmt.format(row[key + "_lo"]), fmt.format(row[key + "_hi"])
        return f"{fmt.format(row[key])} [{lo}, {hi}]"
    return fmt.format(row[key])


def markdown_tables(rows: list[dict], gamma: float | None) -> str:
    out = []
    for d in DISTURBANCES:
        cols = table_columns(d)
        head = ["policy", *[h for _, h, _, _ in cols]]
        if d == "abs_sin" and gamma is not None:
            head.append(f"gain ≤ γ = {gamma:g}")
        out.append(f"### {D_LABEL[d]}\n")
        out.append("| " + " | ".join(head) + " |")
        out.append("|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|")
        for r in (r for r in rows if r["disturbance"] == d):
            cells = [r["label"], *[_cell(r, k, f) for k, _, f, _ in cols]]
            if d == "abs_sin" and gamma is not None:
                cells.append("yes" if r["l2_gain_max"] <= gamma else "no")
            out.append("| " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def per_seed_table(rows: list[dict]) -> str:
    rl = [r for r in rows if "per_seed_ise" in r]
    if not rl:
        return ""
    seeds = sorted({s for r in rl for s in r["per_seed_ise"]}, key=int)
    out = ["| policy | disturbance | " + " | ".join(f"seed {s}" for s in seeds) + " |"]
    out.append("|---|---|" + "---:|" * len(seeds))
    for r in rl:
        cells = [f"{r['per_seed_ise'][s]:.4g}" for s in seeds]
        out.append(f"| {r['label']} | {D_LABEL[r['disturbance']]} | " + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"


def shield_table(rows: list[dict], scores: dict[str, Any]) -> str:
    """What the shield cost: each RL policy with and without it, per disturbance."""
    by = {(r["policy"], r["disturbance"]): r for r in rows}
    out = [
        "| policy | disturbance | ∫‖e‖² dt without → with shield | change | violations % "
        "without → with | shield active % of agent-steps | mean / max shift | infeasible steps |",
        "|---|---|---|---:|---|---:|---|---:|",
    ]
    for learner in LEARNERS:
        algo = learner.key
        key = f"{algo}_shield"
        if key not in scores or (algo, "none") not in by:
            continue
        for d in DISTURBANCES:
            raw, sh = by[(algo, d)], by[(key, d)]
            eps = [ep[d] for g in scores[key].values() for ep in g]
            active = float(np.mean([ep["shield_active_pct"] for ep in eps]))
            shift = float(np.mean([ep["shield_shift_mean"] for ep in eps]))
            smax = float(np.max([ep["shield_shift_max"] for ep in eps]))
            infeas = int(np.sum([ep["shield_infeasible"] for ep in eps]))
            change = 100.0 * (sh["ise"] - raw["ise"]) / raw["ise"] if raw["ise"] else 0.0
            out.append(
                f"| {learner.name} | {D_LABEL[d]} | {raw['ise']:.4g} → {sh['ise']:.4g} | "
                f"{change:+.1f}% | {raw['viol_pct']:.3g} → {sh['viol_pct']:.3g} | "
                f"{active:.3g} | {shift:.3g} / {smax:.3g} | {infeas} |"
            )
    return "\n".join(out) + "\n"


def robustness_md(robust_rows: dict[str, list[dict]], gamma: float | None) -> str:
    out = []
    for rel, rows in robust_rows.items():
        tables = markdown_tables(rows, gamma).replace("### ", f"#### rel = {rel}, ")
        out += [tables]
    return "\n".join(out)


CSV_KEYS = ["policy", "label", "disturbance", "n_seeds", "n_episodes"]


def write_csv(rows: list[dict], path: Path) -> None:
    keys = list(CSV_KEYS) + (["rel"] if any("rel" in r for r in rows) else [])
    for k, _, _, stat in COLUMNS + L2_COLUMNS + MEDIAN_COLUMNS:
        keys += [k, k + "_lo", k + "_hi"] if stat == "mean" else [k]
    with atomic_write(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: fmt_csv(r.get(k, "")) for k in keys})


# --- plots ---------------------------------------------------------------------------------------


def plot_learning_curves(
    ckpt_root: Path, seeds: int, rows: list[dict], path: Path, n_agents: int
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    logged = [
        learner
        for learner in LEARNERS
        if any((ckpt_root / f"{learner.key}_s{s}" / "progress.csv").is_file() for s in range(seeds))
    ] or list(LEARNERS[:1])
    fig, axes = plt.subplots(
        1, len(logged), figsize=(5.5 * len(logged), 3.8), sharey=True, squeeze=False
    )
    axes = axes[0]
    ref = [r for r in rows if r["policy"] == "reference_output_designed"]
    for ax, learner in zip(axes, logged, strict=True):
        for s in range(seeds):
            f = ckpt_root / f"{learner.key}_s{s}" / "progress.csv"
            if not f.is_file():
                continue
            with f.open(newline="") as lines:
                data = [
                    (float(r["time/total_timesteps"]), float(r["rollout/ep_rew_mean"]))
                    for r in csv.DictReader(lines)
                    if r.get("rollout/ep_rew_mean")
                ]
            if data:
                x, y = zip(*data, strict=True)
                ax.plot(x, y, lw=1.2, label=f"seed {s}")
        if ref:
            level = -np.mean([r["ise"] for r in ref]) / n_agents
            label = "reference, output fb, designed: −∫‖e‖²/N"
            ax.axhline(level, color="k", ls="--", lw=1, label=label)
        ax.set_yscale("symlog", linthresh=10.0)
        ax.set_title(f"{learner.name}: mean per-agent episode return")
        ax.set_xlabel("agent-steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("rollout/ep_rew_mean")
    fig.tight_layout()
    cli.save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_trajectories(entries: list[Entry], seed: int, path: Path, env: dict[str, Any]) -> None:
    """One panel per policy: every agent's first output against the pattern, one episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(entries)
    cols = 4
    rows_ = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(4 * cols, 2.9 * rows_ + 0.6), sharex=True)
    axes = np.atleast_1d(axes).ravel()
    e0 = bench_env("none", env)
    names = e0.possible_agents
    colors = plt.get_cmap("tab10" if len(names) <= 10 else "viridis")(
        np.linspace(0, 1, len(names)) if len(names) > 10 else np.arange(len(names))
    )
    for k, (ax, e) in enumerate(zip(axes, entries, strict=False)):
        build = e.build[0][1] if e.kind == "rl" else e.build
        r = posc_env.rollout(shielded(e0) if e.shield else e0, build(e0), seed=seed)
        for i, name in enumerate(names):
            ax.plot(r.t, r.y[:, i, 0], lw=0.9, color=colors[i], label=name.replace("agent_", "y_"))
        ax.plot(r.t, r.y0[:, 0], "k--", lw=1.8, label="y0 (pattern)")
        ax.set_title(e.label + (" (seed 0)" if e.kind == "rl" else ""), fontsize=9)
        ax.grid(alpha=0.3)
        if k % cols == 0:
            ax.set_ylabel("y_i(t), first component")
        if k >= n - cols:
            ax.set_xlabel("t [s]")
            ax.tick_params(labelbottom=True)
    for ax in axes[n:]:
        ax.axis("off")
    handles, labels = axes[0].get_legend_handles_labels()
    if len(names) <= 20:
        fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 10), fontsize=9)
    fig.suptitle(f"y_i(t) against y0(t), d = 0, episode seed {seed}", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    cli.save_figure(fig, path, dpi=100)
    plt.close(fig)


# --- main -----------------------------------------------------------------------------------------


def checkpoint_root(args: Args, out: Path) -> Path:
    """Where the RL checkpoints are read (and, with --retrain, written): see ``Args``."""
    if args.checkpoints:
        return Path(args.checkpoints)
    return out / "checkpoints" if args.retrain else Path(SHIPPED)


def run(args: Args) -> dict[str, Any]:
    """The benchmark of ``args``; writes the files (module docstring) and returns the report."""
    import torch
    from tqdm.auto import tqdm

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    load0 = loadavg()
    env_cfg = env_config(args.scenario)
    env = configs.resolve(env_cfg)
    nominal = bench_env("none", env)
    out = Path(args.out)
    ckpt_root = checkpoint_root(args, out)
    train_walls: dict[str, float] = {}
    temporary = bool(args.quick and not args.checkpoints)
    training = temporary or args.retrain
    prefix = "posc_quick_" if temporary else None
    with cli.Children(temp_prefix=prefix) if training else contextlib.nullcontext() as kids:
        if temporary:
            ckpt_root = kids.folder
        if training:
            names = ", ".join(learner.name for learner in LEARNERS)
            print(f"training {args.train_seeds} seeds of {names} into {ckpt_root}")
            train_walls = train_all(
                ckpt_root, args.train_seeds, args.quick, args.progress_bar, args.scenario, kids
            )
        else:
            keys = ",".join(learner.key for learner in LEARNERS)
            print(f"RL checkpoints: {ckpt_root}/{{{keys}}}_s0 ... _s{args.train_seeds - 1}")
        t_eval = time.perf_counter()
        published = nominal.scenario.published is not None
        entries, notes = all_entries(ckpt_root, args.train_seeds, env_cfg, published)
        out.mkdir(parents=True, exist_ok=True)
        n_runs = sum(len(e.build) if e.kind == "rl" else 1 for e in entries)
        n_runs = n_runs * (args.episodes + len(ROBUST_RELS) * args.robust_episodes)
        with tqdm(total=n_runs, desc="episodes", disable=not args.progress_bar) as bar:
            policies = nominal_policies(entries, env)
            scores = evaluate(entries, args.episodes, args.eval_seed, bar, env, policies)
            t_robust = time.perf_counter()
            robust = evaluate_robust(
                entries, args.robust_episodes, args.eval_seed, bar, env, policies
            )
            t_robust = time.perf_counter() - t_robust
        rows = aggregate(entries, scores, args.bootstrap, args.ci_seed)
        robust_rows = {
            rel: [
                {**r, "rel": float(rel)}
                for r in aggregate(entries, sc, args.bootstrap, args.ci_seed)
            ]
            for rel, sc in robust.items()
        }
        gamma = nominal.scenario.gamma
        if args.plots:
            n_agents = len(nominal.possible_agents)
            plot_learning_curves(
                ckpt_root, args.train_seeds, rows, inside(out, "learning_curves.png"), n_agents
            )
            plot_trajectories(entries, args.eval_seed, inside(out, "trajectories.png"), env)
        checkpoints = checkpoint_records(
            ckpt_root, [f"{lr.key}_s{s}" for lr in LEARNERS for s in range(args.train_seeds)]
        )
    tables = markdown_tables(rows, gamma)
    write_csv(rows + [r for rr in robust_rows.values() for r in rr], inside(out, "benchmark.csv"))
    md = [
        "# posc_env benchmark",
        "",
        f"Env `{CONFIG}`: `{json.dumps(env_cfg)}`; {args.episodes} episodes per policy (seeds "
        f"{args.eval_seed} ... {args.eval_seed + args.episodes - 1}), each run with d = 0 and "
        f"d = |sin(0.01 t)|; RL rows pool {args.train_seeds} training seeds. "
        "Mean [95% bootstrap CI].",
        "",
        tables,
        "#### Reference rows: sampled-data certificate and adversarial starts",
        "",
        "Positive by certificate: the exact one-step matrix of the held loop at this dt is "
        "nonnegative (`Design.info['sampled']`, docs/reproduction.md). Adversarial starts: "
        "x(0) = e_k on every agent, xi(0) = 0, w(0) = 0, d = 0, one episode per k. Certified L2 "
        "gain: the largest per-type gain the design verified, of the continuous-time loop for "
        "the continuous designs and of the sampled loop (its gain at z = 1) for the sampled "
        "design; the empirical gains are the L2 gain column above.",
        "",
        certificate_table(entries, env_cfg),
        "",
        "#### What the positivity shield cost",
        "",
        "The shield (`posc_env.safety.positivity_shield`) replaces each action by the closest "
        "one in the action box that keeps the next sampled state nonnegative for every "
        "nonnegative disturbance (it reads the true state and the exact ZOH matrices). Shift: "
        "‖u_applied − clip(a)‖ per agent-step.",
        "",
        shield_table(rows, scores),
        "#### RL: mean ∫‖e‖² dt per training seed",
        "",
        per_seed_table(rows),
    ]
    md += ["#### Checkpoints", "", *checkpoint_table(checkpoints)]
    md += [
        "",
        "### Robustness: perturbed plants",
        "",
        "Every policy as above (built on the nominal model: the reference designed on it and "
        "its observer running it; the shield uses the true, perturbed plant), on plants drawn "
        "by `posc_env.scenarios.perturb(paper, rel, seed=eval_seed + k)` (every nonzero entry "
        "of A_i, B_i, C_i, D_i within ±rel, signs and zeros kept, each agent its own draw); "
        f"episode k also resets with seed eval_seed + k; {args.robust_episodes} episodes per "
        "level (k = 0 ... robust_episodes - 1). Same columns.",
        "",
        robustness_md(robust_rows, gamma),
    ]
    md += [f"Note: {n}" for n in notes]
    atomic_write_text(inside(out, "benchmark.md"), "\n".join(md) + "\n")
    recorded = {k: v for k, v in asdict(args).items() if k not in MACHINE_ARGS}
    if not temporary:
        recorded["checkpoints"] = str(ckpt_root)
    result = {
        "args": recorded,
        "config": CONFIG,
        "env": env_cfg,
        "gamma": gamma,
        "rows": rows,
        "robust_rows": robust_rows,
        "episodes": {k: {str(g): v for g, v in s.items()} for k, s in scores.items()},
        "robust_episodes": {
            rel: {k: {str(g): v for g, v in s.items()} for k, s in sc.items()}
            for rel, sc in robust.items()
        },
        "checkpoints": checkpoints,
        "notes": notes,
    }
    atomic_write_text(inside(out, "benchmark.json"), json.dumps(result, indent=1) + "\n")
    wall = time.perf_counter() - t0
    timing = {
        "command": " ".join([PROG, *sys.argv[1:]]) if __name__ == "__main__" else None,
        "started": started,
        "total_s": round(wall, 2),
        "evaluation_s": round(time.perf_counter() - t_eval, 2),
        "robustness_s": round(t_robust, 2),
        "training_s": train_walls,
        "loadavg_start": load0,
        "loadavg_end": loadavg(),
        "cpu_count": os.cpu_count(),
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    atomic_write_text(inside(out, "timing.json"), json.dumps(timing, indent=1) + "\n")
    result["timing"] = timing
    print(tables)
    print(
        f"wrote {out}/benchmark.md, .csv, .json and timing.json in {wall:.0f} s "
        f"(evaluation {timing['evaluation_s']:.0f} s, robustness {t_robust:.0f} s; "
        f"load average {load0} at the start)"
    )
    if out.resolve() == RESULTS_DIR.resolve():
        # the committed results: the README's and docs' generated blocks follow them
        for changed in write_blocks():
            print(f"rendered the generated blocks of {changed} from {out}")
    return result


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """``python -m baselines.compare``; returns the report (the JSON plus ``timing``)."""
    argv = sys.argv[1:] if argv is None else argv
    args = cli.parse_args(Args, argv, __doc__.split("\n")[0], prog=PROG, checks=CHECKS)
    if args.suite:
        from baselines import suite

        return suite.main(args, argv)
    if args.quick:
        if not cli.given(argv, "episodes"):
            args.episodes = 3
        if not cli.given(argv, "robust_episodes"):
            args.robust_episodes = 2
        if not cli.given(argv, "bootstrap"):
            args.bootstrap = 200
    if not args.out:
        args.out = DEFAULT_OUT[args.quick]
    check_outputs(args)
    args.robust_episodes = min(args.robust_episodes, args.episodes)
    return run(args)


if __name__ == "__main__":
    from scripts.threads import limit_blas_threads

    limit_blas_threads("baselines.compare", sys.argv[1:])
    cli.main(main, PROG)
