"""Reports rendered from the committed results: every generated block of the README and docs.

Every number that the README and ``docs/*.md`` state about *results* (what the RL rows reach,
what the shield costs, what robustness shows, the suite's conclusions) sits between
``<!-- name:start -->`` and ``<!-- name:end -->`` markers and is rendered by a function of this
module from ``results/*.json`` (:data:`BLOCKS` lists them: page, name, renderer). The
commands that write the committed results render them again when their ``--out`` is
``results/``: ``python -m baselines.compare --out results`` and ``python -m baselines.compare
--suite --out results`` (:func:`write_blocks`). By hand:

    python -m baselines.report            # print the README's summary table
    python -m baselines.report --write    # render every block of the README and docs/
    python -m baselines.report --check    # exit 1, naming each block that differs

``tests/test_readme.py`` renders every block from the committed results and fails on any
difference (rendering only: no rollout, no training). The full tables are in
``docs/benchmark.md`` and ``results/suite.md``.

It also holds what the benchmark (``python -m baselines.compare``) and the task suite
(:mod:`baselines.suite`) share in writing their reports: the checks of where they go
(:func:`check_outputs`), CSV cells (:func:`fmt_csv`), the load average of the timing files
(:func:`loadavg`) and the arguments kept out of the JSON reports (:data:`MACHINE_ARGS`).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The README's rows, best first: the best certified reference, the paper's controller form,
#: the RL rows that control (PPO, the residual learner, MAPPO), the heuristic and zero input.
SUMMARY_POLICIES = (
    "reference_state_sampled",
    "reference_output_designed",
    "ppo",
    "residual",
    "mappo",
    "consensus",
    "zero",
)
ROOT = Path(__file__).resolve().parents[1]
#: The committed results the generated blocks are rendered from.
RESULTS_DIR = ROOT / "results"
RESULTS = RESULTS_DIR / "benchmark.json"


def _num(value: float) -> str:
    return f"{value:.4g}"


def summary_table(benchmark: Mapping[str, Any], policies: Sequence[str] = SUMMARY_POLICIES) -> str:
    """The benchmark's summary as a Markdown table, one row per policy.

    Parameters
    ----------
    benchmark
        The contents of ``benchmark.json`` (``python -m baselines.compare``): its ``rows``
        (one per policy and disturbance) and ``gamma``.
    policies
        The policy keys to show, in order (``rows[k]["policy"]``).

    Returns
    -------
    str
        A Markdown table: mean ``∫‖e‖² dt`` with ``d = 0`` and with ``d = |sin(0.01 t)|``, the
        share of steps with a negative state (the larger of the two runs), and the largest
        empirical L2 gain against the bound ``γ``.

    Raises
    ------
    KeyError
        A policy that has no row for both disturbances.
    """
    rows = {(r["policy"], r["disturbance"]): r for r in benchmark["rows"]}
    gamma = benchmark.get("gamma")
    head = ["policy", "∫‖e‖² dt, d = 0", "∫‖e‖² dt, d = \\|sin(0.01 t)\\|", "violations %"]
    head.append("L2 gain (max)" + (f", γ = {gamma:g}" if gamma is not None else ""))
    out = ["| " + " | ".join(head) + " |", "|---|---:|---:|---:|---:|"]
    for key in policies:
        r0, rd = rows[(key, "none")], rows[(key, "abs_sin")]
        viol = max(r0["viol_pct"], rd["viol_pct"])
        cells = [r0["label"], _num(r0["ise"]), _num(rd["ise"]), _num(viol), _num(rd["l2_gain_max"])]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


# --- prose rendered from the results ---------------------------------------------------------

#: The benchmark's anchor: the suite's anchor on the paper's state-feedback tasks.
ANCHOR = "reference_state_sampled"
#: The learners the prose speaks of, in order (key, short name).
LEARNER_NAMES = (
    ("ppo", "PPO"),
    ("ppo_lag", "PPO-Lagrangian"),
    ("residual", "the residual learner"),
    ("mappo", "MAPPO"),
    ("ippo", "IPPO"),
    ("sac", "SAC"),
    ("ppo_ind", "independent PPO"),
)


def _rel(x: float, ref: float) -> str:
    """``"21 % below"`` / ``"8.7 % above"`` (``x`` against ``ref``), ``"8.75×"`` from twice."""
    if x <= 0 or ref <= 0:
        return "not comparable with"
    if x >= 2 * ref:
        return f"{x / ref:.3g}×"
    pct = 100.0 * (x - ref) / ref
    return f"{abs(pct):.2g} % {'below' if pct < 0 else 'above'}"


def _pct(x: float) -> str:
    """A percentage: 3 significant digits from 1 %, 2 below."""
    return f"{x:.3g} %" if abs(x) >= 1 else f"{x:.2g} %"


def _rows(benchmark: Mapping[str, Any]) -> dict[tuple[str, str], Mapping[str, Any]]:
    return {(r["policy"], r["disturbance"]): r for r in benchmark["rows"]}


def _viol(r: Mapping[str, Any]) -> str:
    """A row's violations: none, or the share of steps and the smallest state."""
    if r["viol_pct"] == 0 and r["min_x"] >= -1e-9:
        return "no violation"
    return f"violations in {_pct(r['viol_pct'])} of steps (min x = {r['min_x']:.3g})"


def readme_conclusions(benchmark: Mapping[str, Any], suite: Mapping[str, Any]) -> str:
    """The README's sentences under the summary table: the best learner against the anchor on
    the benchmark (median J, violations) and on the suite (IQM cost ratio), from
    ``benchmark.json`` and ``suite.json``."""
    rows = _rows(benchmark)
    a0 = rows[(ANCHOR, "none")]
    p0 = rows[("ppo", "none")]
    out = [
        f"On `bench-v0` with d = 0, PPO's median ∫‖e‖² dt is {_num(p0['ise_median'])}, "
        f"{_rel(p0['ise_median'], a0['ise_median'])} the certified anchor's "
        f"{_num(a0['ise_median'])} ({a0['label']}); it has {_viol(p0)}, and no certificate "
        "bounds it."
    ]
    if ("residual", "none") in rows:
        r0 = rows[("residual", "none")]
        out.append(
            f"The residual learner (a correction behind the shield) reaches "
            f"{_num(r0['ise_median'])} with {_viol(r0)}."
        )
    agg = _suite_common(suite)
    if agg:
        set_name, by = agg
        parts = [
            f"{name} {_ci_text(by[key])}"
            for key, name in (("ppo", "PPO"), ("residual", "residual"), ("mappo", "MAPPO"))
            if key in by
        ]
        out.append(
            f"On the suite ({set_name}), the IQM cost ratio J_anchor / J (1 is the anchor, "
            f"above 1 beats it) is {', '.join(parts)} "
            "([docs/suite.md](docs/suite.md))."
        )
    out.append(oracle_prices(suite))
    return " ".join(x for x in out if x)


def _ci_text(r: Mapping[str, Any], key: str = "iqm") -> str:
    return f"{r[key]:.3g} [{r[key + '_lo']:.3g}, {r[key + '_hi']:.3g}]"


def _suite_common(suite: Mapping[str, Any]) -> tuple[str, dict[str, Any]] | None:
    """The suite's widest task set where the RL rows apply (its name, aggregate rows by key)."""
    sets: dict[str, dict[str, Any]] = {}
    for r in suite["aggregate"]:
        sets.setdefault(r["task_set"], {})[r["policy"]] = r
    for name, by in sets.items():
        if "ppo" in by:
            return name, by
    return None


def rl_reach(benchmark: Mapping[str, Any]) -> str:
    """docs/benchmark.md's "What the RL rows reach": each learner's median J against the
    anchor's (d = 0 and d = |sin|), its violations, steady-state error, per-seed J and
    largest empirical gain, from ``benchmark.json``."""
    rows = _rows(benchmark)
    a0, ad = rows[(ANCHOR, "none")], rows[(ANCHOR, "abs_sin")]
    gamma = benchmark.get("gamma")
    out = [
        f"**What the RL rows reach.** Against the anchor ({a0['label']}: median ∫‖e‖² dt "
        f"{_num(a0['ise_median'])} with d = 0, {_num(ad['ise_median'])} with d = |sin|, final "
        f"RMS error {a0['final_rms']:.2g} with d = 0):"
    ]
    for key, name in LEARNER_NAMES:
        if (key, "none") not in rows:
            continue
        r0, rd = rows[(key, "none")], rows[(key, "abs_sin")]
        seeds = r0.get("per_seed_ise", {})
        per_seed = (
            "; per training seed " + ", ".join(_num(seeds[s]) for s in sorted(seeds, key=int))
            if seeds
            else ""
        )
        gain = f"{rd['l2_gain_max']:.3g}" + (f" (γ = {gamma:g})" if gamma is not None else "")
        out.append(
            f"{name[0].upper() + name[1:]}'s median is {_num(r0['ise_median'])}, "
            f"{_rel(r0['ise_median'], a0['ise_median'])} the anchor's (mean "
            f"{_num(r0['ise'])}{per_seed}), {_num(rd['ise_median'])} with d = |sin|; "
            f"{_viol(r0)} with d = 0; final RMS error {r0['final_rms']:.2g}; largest "
            f"empirical L2 gain {gain}."
        )
    out.append(
        "No learner's gain or positivity is certified: they are what these "
        f"{2 * a0['n_episodes']} episodes per training seed show."
    )
    return " ".join(out)


def reference_guarantees(benchmark: Mapping[str, Any]) -> str:
    """docs/benchmark.md's measured side of "How the reference's guarantees show": the
    reference rows' violations, smallest state, final error and largest empirical gain, from
    ``benchmark.json``."""
    refs = [r for r in benchmark["rows"] if r["policy"].startswith("reference")]
    gamma = benchmark.get("gamma")
    viol = max(r["viol_pct"] for r in refs)
    min_x = min(r["min_x"] for r in refs)
    rms0 = max(r["final_rms"] for r in refs if r["disturbance"] == "none")
    gains = ", ".join(
        f"{r['l2_gain_max']:.3g} ({r['label'].removeprefix('reference, ')})"
        for r in refs
        if r["disturbance"] == "abs_sin"
    )
    n = refs[0]["n_episodes"] * 2
    pos = (
        f"every reference row has 0 % violating steps and its smallest state stays positive "
        f"in all {n} episodes (min x = {min_x:.3g})"
        if viol == 0 and min_x >= -1e-9
        else f"the reference rows violate in up to {_pct(viol)} of steps (min x = {min_x:.3g})"
    )
    return (
        f"Measured: {pos}; with d = 0 the final RMS error is at most {rms0:.2g}; the largest "
        f"empirical L2 gains with d = |sin| are {gains}"
        + (
            f", all ≤ γ = {gamma:g}"
            if gamma is not None
            and all(r["l2_gain_max"] <= gamma for r in refs if "l2_gain_max" in r)
            else ""
        )
        + "."
    )


def _shield_stats(benchmark: Mapping[str, Any], key: str, d: str) -> dict[str, float]:
    eps = [ep[d] for group in benchmark["episodes"][key].values() for ep in group]
    return {
        "active": float(sum(ep["shield_active_pct"] for ep in eps) / len(eps)),
        "shift": float(sum(ep["shield_shift_mean"] for ep in eps) / len(eps)),
        "max": float(max(ep["shield_shift_max"] for ep in eps)),
        "infeasible": float(sum(ep["shield_infeasible"] for ep in eps)),
    }


def shield_cost(benchmark: Mapping[str, Any]) -> str:
    """docs/safety.md's "In the benchmark": per learner with a shielded row, violations without
    and with the shield, how often it acts, how far it moves the input and what it costs in J,
    from ``benchmark.json``."""
    rows = _rows(benchmark)
    n = {r["n_episodes"] for r in benchmark["rows"] if r["policy"] == "ppo"}
    out = [
        f"**In the benchmark** (`results/benchmark.md`, {'/'.join(map(str, sorted(n)))} "
        "episodes over the training seeds):"
    ]
    infeasible = 0.0
    for key, name in LEARNER_NAMES:
        sk = f"{key}_shield"
        if (sk, "none") not in rows or sk not in benchmark.get("episodes", {}):
            continue
        raw, sh = rows[(key, "none")], rows[(sk, "none")]
        rawd, shd = rows[(key, "abs_sin")], rows[(sk, "abs_sin")]
        st = _shield_stats(benchmark, sk, "none")
        infeasible += st["infeasible"] + _shield_stats(benchmark, sk, "abs_sin")["infeasible"]
        change = 100.0 * (sh["ise"] - raw["ise"]) / raw["ise"]
        out.append(
            f"{name[0].upper() + name[1:]} has {_viol(raw)} on its own (d = 0); inside the "
            f"shield it has {_viol(sh)} (d = |sin|: {_pct(rawd['viol_pct'])} → "
            f"{_pct(shd['viol_pct'])}). The shield acts on {st['active']:.2g} % of its "
            f"agent-steps (d = 0), with a mean shift of {st['shift']:.2g} (max {st['max']:.3g}), "
            f"and its mean ∫‖e‖² dt moves by {change:+.3g} % ({_num(raw['ise'])} → "
            f"{_num(sh['ise'])})."
        )
    out.append(
        "No step was infeasible."
        if infeasible == 0
        else f"{infeasible:g} steps were infeasible (the shield kept the closest input)."
    )
    return " ".join(out)


def robustness(benchmark: Mapping[str, Any]) -> str:
    """docs/safety.md's "Robustness on perturbed plants": per perturbation level, the
    reference variants' violations and worst gain, the anchor's J, zero input's, the
    learners' mean against median J and the shielded rows' violations, from
    ``benchmark.json``'s ``robust_rows``."""
    gamma = benchmark.get("gamma")
    nominal = _rows(benchmark)
    out = []
    for rel, rows_list in benchmark["robust_rows"].items():
        rows = {(r["policy"], r["disturbance"]): r for r in rows_list}
        refs = [r for r in rows_list if r["policy"].startswith("reference")]
        ref_viol = max(r["viol_pct"] for r in refs)
        worst = max((r for r in refs if "l2_gain_max" in r), key=lambda r: r["l2_gain_max"])
        a0, ad = rows[(ANCHOR, "none")], rows[(ANCHOR, "abs_sin")]
        z0 = rows[("zero", "none")]
        broke = sorted({r["label"] for r in refs if r["viol_pct"] > 0})
        over = sorted(
            {r["label"] for r in refs if gamma is not None and r.get("l2_gain_max", 0) > gamma}
        )
        ref_text = (
            "every reference variant keeps positivity"
            if not broke
            else f"{'; '.join(broke)} leave{'s' if len(broke) == 1 else ''} the positive "
            f"orthant (up to {_pct(ref_viol)} of steps)"
        )
        gain_text = f"the worst empirical gain is {worst['l2_gain_max']:.3g} ({worst['label']})" + (
            f", above γ = {gamma:g} for {'; '.join(over)}"
            if over
            else (f", within γ = {gamma:g}" if gamma is not None else "")
        )
        pct = 100 * float(rel)
        sent = [
            f"At ±{pct:g} % ({a0['n_episodes']} plants), {ref_text}, and {gain_text}. The "
            f"anchor's mean ∫‖e‖² dt is {_num(a0['ise'])} (median {_num(a0['ise_median'])}; "
            f"{_num(nominal[(ANCHOR, 'none')]['ise'])} on the nominal plants) and its largest "
            f"gain {ad['l2_gain_max']:.3g}; zero input's "
            f"{_num(z0['ise'])} (median {_num(z0['ise_median'])})."
        ]
        learners = []
        for key, name in LEARNER_NAMES:
            if (key, "none") not in rows:
                continue
            r = rows[(key, "none")]
            learners.append(
                f"{name} mean {_num(r['ise'])}, median {_num(r['ise_median'])}, {_viol(r)}"
            )
        if learners:
            sent.append("With d = 0: " + "; ".join(learners) + ".")
        shielded = [r for r in rows_list if r["policy"].endswith("_shield")]
        if shielded:
            worst_sh = max(r["viol_pct"] for r in shielded)
            sent.append(
                "The shielded rows have no violation."
                if worst_sh == 0
                else f"The shielded rows violate in up to {_pct(worst_sh)} of steps."
            )
        out.append(" ".join(sent))
    out.append(
        "A mean far above its median says that a few episodes diverge: the median is the "
        "typical episode, which they cannot move."
    )
    return "\n\n".join(out)


def suite_conclusions(suite: Mapping[str, Any]) -> str:
    """docs/suite.md's "What the suite shows": the scale of the zero-normalised score, each
    learner's IQM cost ratio per task (range, best, worst, the uncertain tasks), violations,
    the tasks it does not apply to, and the oracle's bound where there is one, from
    ``suite.json``."""
    per = {(r["task"], r["policy"]): r for r in suite["per_task"]}
    tasks = [t["name"] for t in suite["tasks"]]
    anchors = {t["name"]: t["anchor"] for t in suite["tasks"]}
    labels = suite["policies"]
    # where a violation ends the episode, its J covers a shorter horizon: read the safe ratio
    terminating = [
        t["name"] for t in suite["tasks"] if t.get("env", {}).get("positivity") == "terminate"
    ]

    def score(n: str, r: Mapping[str, Any]) -> float:
        return float(r["safe_ratio_iqm"] if n in terminating else r["ratio_iqm"])

    first = tasks[0]
    z, a = per[(first, "zero")], per[(first, anchors[first])]
    out = []
    p = per.get((first, "ppo"))
    scale = (
        f"On {first} zero input's mean J is {_num(z['J'])} against the anchor's "
        f"{_num(a['J'])}, so every controller's zero-normalised score lands near 1"
    )
    if p and p["status"] == "ok":
        scale += (
            f" (PPO's {p['zero_score']:.4f}) while the cost ratio separates them (PPO's IQM "
            f"{_ci_text(p, 'ratio_iqm')}, median J {_num(p['J_median'])} against "
            f"{_num(a['J_median'])})"
        )
    out.append(scale + ".")
    if terminating:
        out.append(
            f"On {', '.join(terminating)} a violation ends the episode, so the ranges below read "
            "the safe ratio there (0 for an episode with a violation)."
        )
    for key, _ in LEARNER_NAMES:
        ok = [
            (n, per[(n, key)]) for n in tasks if (n, key) in per and per[(n, key)]["status"] == "ok"
        ]
        if not ok:
            continue
        na = [n for n in tasks if (n, key) in per and per[(n, key)]["status"] != "ok"]
        lo_t, lo = min(ok, key=lambda x: score(*x))
        hi_t, hi = max(ok, key=lambda x: score(*x))
        viol = [n for n, r in ok if r["violating_episodes_pct"] > 0]
        sent = (
            f"{labels[key]}: IQM cost ratio {score(lo_t, lo):.3g} ({lo_t}) to "
            f"{score(hi_t, hi):.3g} ({hi_t}) on the {len(ok)} tasks it applies to"
        )
        if viol:
            worst_t, worst = max(
                ((n, per[(n, key)]) for n in viol), key=lambda x: x[1]["violating_episodes_pct"]
            )
            sent += (
                f"; violations in {len(viol)} of them (most on {worst_t}: "
                f"{_pct(worst['violating_episodes_pct'])} of episodes, safe IQM "
                f"{worst['safe_ratio_iqm']:.3g})"
            )
        else:
            sent += "; no violation"
        if na:
            sent += f"; n/a on {', '.join(na)}"
        out.append(sent + ".")
    out.append(oracle_prices(suite) or "No oracle row yet: no task reports a bound.")
    return " ".join(out)


def _gap_text(r: Mapping[str, Any]) -> str:
    """A share of the gap closed with its interval; below -1 (the policy is worse than the
    anchor by more than the whole anchor-oracle gap, e.g. diverging episodes) as ``below -1``:
    the share is unbounded below, and its digits there say nothing."""
    if r["gap_closed_iqm"] < -1.0:
        return "below -1"
    return _ci_text(r, "gap_closed_iqm")


def oracle_prices(suite: Mapping[str, Any]) -> str:
    """The sentence on the oracle's bound per task, from ``suite.json``: the price of
    distributed, certified control ``J_anchor / J_oracle`` (IQM of J) and PPO's share of the
    gap closed where PPO applies; ``""`` when no task has an oracle row."""
    tasks = [t for t in suite.get("tasks", ()) if t.get("oracle")]
    if not tasks:
        return ""
    per = {(r["task"], r["policy"]): r for r in suite["per_task"]}
    oracle = tasks[0]["oracle"]
    prices = []
    for t in tasks:
        o, a = per[(t["name"], t["oracle"])], per[(t["name"], t["anchor"])]
        prices.append(f"{t['name']} {a['J_iqm'] / o['J_iqm']:.3g}")
    gaps = [
        f"{t['name']} {_gap_text(per[(t['name'], 'ppo')])}"
        for t in tasks
        if per.get((t["name"], "ppo"), {}).get("status") == "ok"
        and "gap_closed_iqm" in per[(t["name"], "ppo")]
    ]
    out = (
        f"The {suite['policies'][oracle]} bounds what any controller reaches; the price of "
        f"distributed, certified control, J_anchor / J_oracle (IQM of J), is "
        f"{', '.join(prices)}."
    )
    if gaps:
        out += f" PPO's share of that gap closed (IQM): {', '.join(gaps)}."
    return out


def suite_summary(suite: Mapping[str, Any]) -> str:
    """The README's table of the suite, one row per task (``suite.json``): the anchor's and
    the oracle's J (IQM), the price J_anchor / J_oracle, and the best learner of the task (the
    highest IQM cost ratio among the RL rows, shielded ones included; the safe ratio where a
    violation ends the episode) with its J, cost ratio and share of the gap closed."""
    per = {(r["task"], r["policy"]): r for r in suite["per_task"]}
    learners = {k for k, _ in LEARNER_NAMES}
    lines = [
        "| task | anchor J | oracle J | price J_anchor / J_oracle | best learner | its J | "
        "cost ratio J_anchor / J | gap closed |",
        "|---|---:|---:|---:|---|---:|---:|---:|",
    ]
    for t in suite["tasks"]:
        name = t["name"]
        a = per[(name, t["anchor"])]
        o = per.get((name, t.get("oracle") or ""))
        field = (
            "safe_ratio_iqm" if t.get("env", {}).get("positivity") == "terminate" else "ratio_iqm"
        )
        rows = [
            r
            for (n, k), r in per.items()
            if n == name and k.removesuffix("_shield") in learners and r["status"] == "ok"
        ]
        best = max(rows, key=lambda r: r[field], default=None)
        cells = [name, _num(a["J_iqm"])]
        cells += [_num(o["J_iqm"]), f"{a['J_iqm'] / o['J_iqm']:.3g}"] if o else ["–", "–"]
        if best is None:
            cells += ["none", "–", "–", "–"]
        else:
            gap = _gap_text(best) if "gap_closed_iqm" in best else "–"
            safe = " (safe)" if field == "safe_ratio_iqm" else ""
            cells += [best["label"], _num(best["J_iqm"]), f"{best[field]:.3g}{safe}", gap]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def suite_timing(timing: Mapping[str, Any]) -> str:
    """docs/suite.md's sentence on how long the committed suite run took
    (``suite_timing.json``)."""
    load = timing.get("loadavg_start")
    load_text = f", load average {load[0]:g} at its start" if load else ""
    return (
        f"The committed `results/suite.*` took {timing['total_s']:.0f} s "
        f"({timing['evaluation_s']:.0f} s of episodes) on {timing.get('cpu_count')} cores"
        f"{load_text}, started {timing['started'][:10]}."
    )


# --- the generated blocks -----------------------------------------------------------------


@dataclass(frozen=True)
class Block:
    """One generated block: ``<!-- name:start -->`` ... ``<!-- name:end -->`` of ``page``
    (relative to the repository), rendered by ``render(results)``."""

    page: str
    name: str
    render: Callable[[Results], str]


class Results:
    """The committed results of one folder, each file read once on first use."""

    def __init__(self, folder: Path = RESULTS_DIR) -> None:
        self.folder = Path(folder)
        self._cache: dict[str, Any] = {}

    def json(self, name: str) -> Any:
        if name not in self._cache:
            self._cache[name] = json.loads((self.folder / name).read_text(encoding="utf-8"))
        return self._cache[name]

    def text(self, name: str) -> str:
        return (self.folder / name).read_text(encoding="utf-8")

    @property
    def benchmark(self) -> Any:
        return self.json("benchmark.json")

    @property
    def suite(self) -> Any:
        return self.json("suite.json")


# --- the suite's aggregate table (baselines.suite writes it, the docs' block renders it) ---------

#: What the gap-closed cells say on a task without an oracle row.
NO_ORACLE = "no oracle"


def ci_cell(row: dict[str, Any], key: str) -> str:
    """``value [lo, hi]`` of ``row[key]`` and its interval, in the suite's number format."""
    from posc_env.evaluation.suite import fmt

    return f"{fmt(row[key])} [{fmt(row[key + '_lo'])}, {fmt(row[key + '_hi'])}]"


def gap_cell(row: dict[str, Any], key: str) -> str:
    """The gap-closed cell of ``row``, or :data:`NO_ORACLE` on a task without an oracle."""
    return ci_cell(row, key) if key in row else NO_ORACLE


def aggregate_table(rows: list[dict[str, Any]], oracle: bool | None = None) -> str:
    """The aggregate rows as Markdown: the cost ratio's IQM and mean, the safe ratio's, the
    zero-normalised IQM and, with an oracle (default: any row has a gap closed), the gap
    closed."""
    if oracle is None:
        oracle = any("gap_closed_iqm" in r for r in rows)
    gap_head, gap_rule = (" gap closed IQM [95% CI] |", "---:|") if oracle else ("", "")
    out = [
        "| task set | policy | J_anchor/J IQM [95% CI] | J_anchor/J mean [95% CI] "
        "| safe IQM [95% CI] | safe mean [95% CI] | zero-normalised IQM [95% CI] |"
        f"{gap_head} episodes with a violation % |",
        "|---|---|---:|---:|---:|---:|---:|" + gap_rule + "---:|",
    ]
    for r in rows:
        gap = f" {gap_cell(r, 'gap_closed_iqm')} |" if oracle else ""
        out.append(
            f"| {r['task_set']} | {r['label']} | {ci_cell(r, 'iqm')} | {ci_cell(r, 'mean')} | "
            f"{ci_cell(r, 'safe_iqm')} | {ci_cell(r, 'safe_mean')} | "
            f"{ci_cell(r, 'zero_iqm')} |{gap} "
            f"{r['violating_episodes_pct']:.3g} |"
        )
    return "\n".join(out) + "\n"


def _suite_aggregate(res: Results) -> str:
    return aggregate_table(res.suite["aggregate"]).rstrip("\n")


def _benchmark_results(res: Results) -> str:
    return res.text("benchmark.md").split("\n", 1)[1].strip()


BLOCKS: tuple[Block, ...] = (
    Block("README.md", "summary", lambda r: summary_table(r.benchmark)),
    Block("README.md", "conclusions", lambda r: readme_conclusions(r.benchmark, r.suite)),
    Block("README.md", "suite-summary", lambda r: suite_summary(r.suite)),
    Block("docs/benchmark.md", "results", _benchmark_results),
    Block("docs/benchmark.md", "rl-reach", lambda r: rl_reach(r.benchmark)),
    Block("docs/benchmark.md", "reference-guarantees", lambda r: reference_guarantees(r.benchmark)),
    Block("docs/safety.md", "shield-cost", lambda r: shield_cost(r.benchmark)),
    Block("docs/safety.md", "robustness", lambda r: robustness(r.benchmark)),
    Block("docs/suite.md", "suite-aggregate", _suite_aggregate),
    Block("docs/suite.md", "suite-conclusions", lambda r: suite_conclusions(r.suite)),
    Block("docs/suite.md", "suite-timing", lambda r: suite_timing(r.json("suite_timing.json"))),
)


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:start -->\n", f"\n<!-- {name}:end -->"


def _split(text: str, name: str, where: str) -> tuple[str, str, str]:
    """``(before and the start marker, the content, the end marker and after)``; an empty
    block (the end marker on the line after the start marker) has content ``""``."""
    start, end = markers(name)
    if text.count(start) != 1 or text.count(end.lstrip("\n")) != 1:
        raise ValueError(f"{where}: expected one {start.strip()} ... {end.strip()} block")
    head, rest = text.split(start, 1)
    if rest.startswith(end.lstrip("\n")):
        return head + start, "", rest
    if end not in rest:
        raise ValueError(f"{where}: {end.strip()} comes before {start.strip()}")
    body, tail = rest.split(end, 1)
    return head + start, body, end + tail


def read_block(text: str, name: str, where: str = "page") -> str:
    """The text between the ``name`` markers of ``text`` (each exactly once)."""
    return _split(text, name, where)[1]


def replace_block(text: str, name: str, body: str, where: str = "page") -> str:
    """``text`` with the ``name`` block's content replaced by ``body``."""
    head, _, tail = _split(text, name, where)
    if not tail.startswith("\n"):
        tail = "\n" + tail
    return head + body + tail


def render_blocks(results: Path = RESULTS_DIR) -> dict[tuple[str, str], str]:
    """Every block of :data:`BLOCKS` rendered from the results in ``results``."""
    res = Results(results)
    return {(b.page, b.name): b.render(res) for b in BLOCKS}


def write_blocks(results: Path = RESULTS_DIR, root: Path = ROOT) -> list[Path]:
    """Render every block into its page under ``root``; returns the pages that changed."""
    pages: dict[str, list[tuple[str, str]]] = {}
    for (page, name), body in render_blocks(results).items():
        pages.setdefault(page, []).append((name, body))
    changed = []
    for page, blocks in pages.items():
        path = root / page
        text = new = path.read_text(encoding="utf-8")
        for name, body in blocks:
            new = replace_block(new, name, body, page)
        if new != text:
            from posc_env.files import atomic_write_text

            atomic_write_text(path, new)
            changed.append(path)
    return changed


def stale_blocks(results: Path = RESULTS_DIR, root: Path = ROOT) -> list[str]:
    """``"page: name"`` of every block whose text is not what the results render."""
    return [
        f"{page}: {name}"
        for (page, name), body in render_blocks(results).items()
        if read_block((root / page).read_text(encoding="utf-8"), name, page) != body
    ]


def main(argv: list[str] | None = None) -> str:
    """Print the summary table of a ``benchmark.json`` (default: the committed one); with
    ``--write`` render every generated block of the README and docs from ``results/``, with
    ``--check`` exit 1 naming each block that differs."""
    parser = argparse.ArgumentParser(prog="python -m baselines.report", description=__doc__)
    parser.add_argument("benchmark", nargs="?", type=Path, default=RESULTS)
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="render the README's and docs' blocks")
    mode.add_argument("--check", action="store_true", help="exit 1 if a block is stale")
    args = parser.parse_args(argv)
    if args.write:
        changed = write_blocks(args.benchmark.parent)
        text = "\n".join(f"rendered {p.relative_to(ROOT)}" for p in changed) or "up to date"
        print(text)
        return text
    if args.check:
        stale = stale_blocks(args.benchmark.parent)
        if stale:
            raise SystemExit("stale generated blocks (python -m baselines.report --write):\n"
                             + "\n".join(stale))  # fmt: skip
        print("every generated block is up to date")
        return ""
    table = summary_table(json.loads(args.benchmark.read_text(encoding="utf-8")))
    print(table)
    return table


# --- shared by the benchmark and the suite ---------------------------------------------------


def fmt_csv(v: Any) -> Any:
    """A value as the CSV files write it (floats to 10 significant digits)."""
    return f"{v:.10g}" if isinstance(v, float) else v


def loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages, rounded (None where the system has none)."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


#: Arguments that say how the run was done, not what it computed (kept out of benchmark.json).
MACHINE_ARGS = ("out", "progress_bar", "blas_threads", "checkpoints")


def check_outputs(args: Any) -> None:
    """Before the run: ``--out`` can be written (``--retrain``'s checkpoints go there too),
    ``--checkpoints`` is a folder, ``--scenario`` loads (for the suite and the benchmark
    alike). ``args``: a :class:`baselines.compare.Args`."""
    from baselines.entries import env_config  # here: the summary table needs no posc_env
    from posc_env.envs import configs
    from posc_env.errors import ValidationError
    from scripts import cli

    cli.check_writable(args.out, "--out")
    if args.checkpoints and not Path(args.checkpoints).is_dir():
        raise ValidationError(f"--checkpoints {args.checkpoints} is not a folder")
    configs.resolve(env_config(args.scenario))


if __name__ == "__main__":
    main()


def checkpoint_records(root: Path, names: Sequence[str]) -> dict[str, dict[str, Any]]:
    """How each checkpoint ``root/<name>`` was trained, from its config.json: command, git
    record, agent-steps, wall time and steps per second."""
    from posc_env.rl.checkpoint import read_json

    out = {}
    for name in names:
        cfg = read_json(root / name / "config.json")
        out[name] = {
            k: cfg.get(k) for k in ("command", "git", "total_timesteps", "wall_time_s", "fps")
        }
    return out


def checkpoint_table(checkpoints: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The markdown lines of a table of :func:`checkpoint_records`."""
    md = [
        "| checkpoint | command | agent-steps | wall time [s] | steps/s | commit |",
        "|---|---|---:|---:|---:|---|",
    ]
    for name, c in checkpoints.items():
        git = c.get("git") or {}
        commit = (git.get("commit") or "?")[:10] + (" (dirty)" if git.get("dirty") else "")
        md.append(
            f"| {name} | `{c.get('command')}` | {c.get('total_timesteps')} | "
            f"{c.get('wall_time_s')} | {c.get('fps')} | {commit} |"
        )
    return md
