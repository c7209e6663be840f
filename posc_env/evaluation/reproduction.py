"""Reproduce the simulation section of the paper (its Figs. 2-3, which the source lacks).

Run ``python -m posc_env.evaluation.reproduction --out DIR`` (``--help`` for the options). It

1. takes the paper's gains (``--gains published``, the published ones, verified) or designs them
   afresh (``--gains designed``), for the output-feedback controller ``con-obs-2`` or the
   state-feedback one ``con-obs-1`` (``--feedback``);
2. prints the regulator solutions next to the published ones, the gains, ``mu`` against
   Lemma 1's bound, and ``lambda_2(L_p)`` of both graphs;
3. integrates the continuous-time closed loop (:mod:`posc_env.evaluation.closed_loop`) with ``d =
0`` and
   with ``d = |sin(0.01 t)|`` from one initial state (``--x0 FILE.json`` mapping agent name to
   state, else uniform in [0, 7] from ``numpy.random.default_rng(--seed)``);
4. writes ``DIR/metrics.json`` and the PNG figures listed in :data:`FIGURES`.

``metrics.json``::

    {"gains", "feedback", "mu", "gamma", "lambda2", "lemma1_bound", "x0", "seed",
     "regulator": {agent: {"X", "U"}}, "gains_used": {agent: {"K1", "K2", "K3"}},
     "runs": {"undisturbed": R, "disturbed": R}}
    R = {"horizon", "int_d2", "min_state", "min_observer", "min_generator",
         "agents": {agent: {"int_e2", "final_abs_err", "min_state", "l2_gain"}}}

``min_state`` is over all state components and sample times, ``min_observer`` over the
observer states xi (null with state feedback) and ``min_generator`` over the reference
generator's w (Lemma 1 keeps it nonnegative); ``l2_gain`` (disturbed run only,
else null) is ``sqrt(∫||e_d - e_0||^2 / ∫||d||^2)``, the disturbance's own contribution to the
error against the disturbance, both integrals by the trapezoidal rule on the sample grid.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posc_env.control import lemma1_bound
from posc_env.control.gains import Design
from posc_env.errors import ValidationError
from posc_env.evaluation import metrics
from posc_env.evaluation.closed_loop import ClosedLoop, Trajectory
from posc_env.model.scenario import Scenario
from posc_env.policies.reference import resolve_design
from posc_env.scenarios import paper, published_for
from posc_env.validation import (
    Array,
    as_vector,
    check_choice,
    check_nonnegative,
    check_positive_scalar,
)

#: Figure files written to the output folder, with what they show.
FIGURES = {
    "fig2a_states.png": "components of x_1, x_3, x_5, d = 0",
    "fig2b_outputs.png": "all y_i(t) and y0(t), d = 0",
    "fig2c_errors.png": "|e_i(t)| on a log scale, d = 0 (not in the paper)",
    "fig3a_states.png": "components of x_1, x_3, x_5, d = |sin(0.01 t)|",
    "fig3b_l2.png": "∫||e_i||^2 against gamma^2 ∫||d||^2, d = |sin(0.01 t)|",
}
#: Agents whose states the paper plots.
PLOTTED = ("agent_1", "agent_3", "agent_5")
#: Default sample spacing of the continuous-time runs (seconds).
SAMPLE_DT = 0.05


@dataclass(frozen=True)
class Reproduction:
    """Everything one reproduction computed (see :func:`reproduce`)."""

    scenario: Scenario
    design: Design
    feedback: str
    x0: Array
    seed: int | None
    undisturbed: Trajectory
    disturbed: Trajectory
    metrics: dict[str, Any]


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def load_x0(path: str | Path, scenario: Scenario) -> dict[str, Array]:
    """Initial states from a JSON file ``{agent: [x_1, ..., x_n]}`` (agents may be left out)."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ValidationError(f"--x0: cannot read {str(path)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ValidationError(f"--x0: {str(path)!r} is not valid JSON ({exc.msg})") from None
    if not isinstance(data, dict):
        raise ValidationError(
            f"--x0: {str(path)!r} must hold a mapping agent -> state; found {type(data).__name__}"
        )
    return data


def initial_state(scenario: Scenario, x0: dict[str, Any] | None, seed: int | None) -> Array:
    """The stacked x(0): ``x0``'s entries, the rest uniform in ``x0_range`` from the seed."""
    rng = np.random.default_rng(seed)
    lo, hi = scenario.x0_range
    sizes = [a.n for a in scenario.agents]
    x = rng.uniform(lo, hi, size=sum(sizes))
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    names = scenario.agent_names
    for name, value in (x0 or {}).items():
        if name not in names:
            raise ValidationError(f"x0: unknown agent {name!r}")
        i = names.index(name)
        v = as_vector(value, f"x0[{name!r}]", size=sizes[i])
        check_nonnegative(v, f"x0[{name!r}]")
        x[starts[i] : starts[i + 1]] = v
    return x


def reproduce(
    gains: Any = "published",
    feedback: str = "output",
    horizon: float = 300.0,
    x0: dict[str, Any] | None = None,
    seed: int | None = 0,
    sample_dt: float = SAMPLE_DT,
    scenario: Scenario | None = None,
    quiet: bool = True,
) -> Reproduction:
    """Run both closed loops and score them (no files written; see :func:`main`).

    Parameters
    ----------
    gains : {"published", "designed"} or Design
    feedback : {"output", "state"}
    horizon : float
        Seconds.
    x0 : mapping agent -> (n_i,), optional
        Initial states; agents left out are drawn uniformly in [0, 7] from ``seed``.
    seed : int or None
    sample_dt : float
        Spacing of the sample grid (the ODE solver's accuracy does not depend on it).
    scenario : Scenario, optional
        Default :func:`posc_env.scenarios.paper`.
    """
    fb = check_choice(feedback, "feedback", ("output", "state"))
    T = check_positive_scalar(horizon, "horizon")
    h = check_positive_scalar(sample_dt, "sample_dt")
    sc = paper() if scenario is None else scenario
    t0 = time.perf_counter()
    label = gains if isinstance(gains, str) else gains.source
    _log(f"[1/3] gains: {label}, {fb} feedback ...", quiet)
    design = resolve_design(sc, gains, fb)
    _log(f"      done in {time.perf_counter() - t0:.1f} s", quiet)
    x = initial_state(sc, x0, seed)
    loop = ClosedLoop(sc, design, fb)
    k = max(1, round(T / h))
    t = np.linspace(0.0, T, k + 1)
    runs = {}
    for step, (key, dist) in enumerate((("undisturbed", "none"), ("disturbed", "abs_sin")), 2):
        t1 = time.perf_counter()
        _log(f"[{step}/3] closed loop, {key} (d = {dist}), {T:g} s ...", quiet)
        runs[key] = loop.run(t, x0=x, disturbance=dist)
        _log(
            f"      done in {time.perf_counter() - t1:.1f} s ({runs[key].nfev} evaluations)",
            quiet,
        )
    data = _metrics(sc, design, fb, runs, x, seed)
    return Reproduction(sc, design, fb, x, seed, runs["undisturbed"], runs["disturbed"], data)


def _run_metrics(traj: Trajectory, gains: Array | None) -> dict[str, Any]:
    r = traj.rollout
    ise = metrics.integral_squared_error(r)
    fin = metrics.final_abs_error(r)
    d2 = float(np.trapezoid((r.d**2).sum(axis=1), r.t))
    agents = {}
    for i, a in enumerate(r.agents):
        agents[a] = {
            "int_e2": float(ise[i]),
            "final_abs_err": float(fin[i]),
            "min_state": float(r.agent_state(i).min()),
            "l2_gain": None if gains is None else float(gains[i]),
        }
    return {
        "horizon": float(r.t[-1]),
        "int_d2": d2,
        "min_state": float(r.x.min()),
        "min_observer": None if traj.xi is None else float(traj.xi.min()),
        "min_generator": float(traj.w.min()),
        "agents": agents,
    }


def _metrics(
    sc: Scenario,
    design: Design,
    feedback: str,
    runs: dict[str, Trajectory],
    x0: Array,
    seed: int | None,
) -> dict[str, Any]:
    r0, rd = runs["undisturbed"].rollout, runs["disturbed"].rollout
    gains = metrics.l2_gain(rd, r0)["per_agent"]
    lam = [g.lambda2() for g in sc.graphs]
    bound = lemma1_bound(sc.pattern.A0, sc.graphs)
    xs = r0.x_start
    return {
        "gains": design.source,
        "feedback": feedback,
        "mu": float(design.mu),
        "gamma": None if design.gamma is None else float(design.gamma),
        "lambda2": [float(v) for v in lam],
        "lemma1_bound": bound,
        "seed": seed,
        "x0": {a: x0[xs[i] : xs[i + 1]].tolist() for i, a in enumerate(sc.agent_names)},
        "regulator": {
            a: {"X": np.asarray(g.X).tolist(), "U": np.asarray(g.U).tolist()}
            for a, g in design.agents.items()
        },
        "gains_used": {
            a: {
                "K1": np.asarray(g.K1).tolist(),
                "K2": np.asarray(g.K2).tolist(),
                "K3": None if feedback == "state" or g.K3 is None else np.asarray(g.K3).tolist(),
            }
            for a, g in design.agents.items()
        },
        "runs": {
            "undisturbed": _run_metrics(runs["undisturbed"], None),
            "disturbed": _run_metrics(runs["disturbed"], gains),
        },
    }


# --- printing -------------------------------------------------------------------------------


def _fmt(M: Any) -> list[str]:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    return ["[" + " ".join(f"{v:9.4f}" for v in row) + " ]" for row in M]


def _side_by_side(label: str, left: Any, right: Any | None) -> list[str]:
    a = _fmt(left)
    b = _fmt(right) if right is not None else ["(not published)"]
    width = max(len(s) for s in a)
    rows = max(len(a), len(b))
    a += [""] * (rows - len(a))
    b += [""] * (rows - len(b))
    head = f"    {label:3s} "
    pad = " " * len(head)
    pairs = enumerate(zip(a, b, strict=True))
    return [f"{head if k == 0 else pad}{x:<{width}}   {y}" for k, (x, y) in pairs]


def report(rep: Reproduction) -> str:
    """The text that :func:`main` prints: regulator solutions, gains, mu, lambda_2, results."""
    sc, design, m = rep.scenario, rep.design, rep.metrics
    pub = {}
    if sc.published:
        pub = {k: published_for(sc, k) for k in ("X", "U", "K1", "K2", "K3")}
    lines = [
        f"Gains: {design.source}, {rep.feedback} feedback"
        + (f", gamma = {design.gamma:g}" if design.gamma is not None else ""),
        "",
        "Regulator equations A_i X_i + B_i U_i = X_i A_0, C_i X_i = C_0   (used | published)",
    ]
    for group in sc.agent_types():
        names = [sc.agent_names[i] for i in group]
        a = names[0]
        g = design.agents[a]
        lines.append(f"  {', '.join(names)}:")
        lines += _side_by_side("X", g.X, pub.get("X", {}).get(a))
        lines += _side_by_side("U", g.U, pub.get("U", {}).get(a))
        same = all(np.array_equal(np.asarray(design.agents[b].K2), np.asarray(g.K2)) for b in names)
        if not same:
            lines.append("    (gains differ between these agents; the first is shown)")
    lines += ["", "Gains (used | published)"]
    for group in sc.agent_types():
        names = [sc.agent_names[i] for i in group]
        a = names[0]
        g = design.agents[a]
        lines.append(f"  {', '.join(names)}:")
        lines += _side_by_side("K1", g.K1, pub.get("K1", {}).get(a))
        lines += _side_by_side("K2", g.K2, pub.get("K2", {}).get(a))
        if rep.feedback == "output":
            lines += _side_by_side(
                "K3", np.asarray(g.K3).T, np.asarray(pub["K3"][a]).T if pub else None
            )
        cert = g.certificate
        if cert.l2_gain is not None:
            lines.append(f"    certified zero-frequency (L2) gain d -> e: {cert.l2_gain:.4f}")
    lam = m["lambda2"]
    lines += [
        "",
        f"Generator: mu = {m['mu']:g}; Lemma 1 needs mu >= ||A0|| / min_p lambda_2(L_p) + 1"
        f" = {m['lemma1_bound']:.4f}",
        "  " + ", ".join(f"lambda_2(L_{p + 1}) = {v:.4f}" for p, v in enumerate(lam)),
        "",
        f"Closed loop over {m['runs']['undisturbed']['horizon']:g} s (continuous time)",
    ]
    u, d = m["runs"]["undisturbed"], m["runs"]["disturbed"]
    lines.append(
        f"  min state: d = 0: {u['min_state']:.4g}; d = |sin(0.01 t)|: {d['min_state']:.4g};"
        f"  ∫||d||^2 = {d['int_d2']:.4g}"
    )
    for label, key in (("observer xi", "min_observer"), ("generator w", "min_generator")):
        if u[key] is not None:
            lines.append(f"  min {label}: d = 0: {u[key]:.4g}; d = |sin(0.01 t)|: {d[key]:.4g}")
    lines.append(
        f"  {'agent':9s} {'|e(T)|, d=0':>12s} {'∫|e|², d=0':>12s} {'|e(T)|, d':>12s} "
        f"{'∫|e|², d':>12s} {'L2 gain':>9s}"
    )
    for a in sc.agent_names:
        ua, da = u["agents"][a], d["agents"][a]
        lines.append(
            f"  {a:9s} {ua['final_abs_err']:12.3e} {ua['int_e2']:12.4g} "
            f"{da['final_abs_err']:12.4g} {da['int_e2']:12.4g} {da['l2_gain']:9.4f}"
        )
    return "\n".join(lines)


# --- figures --------------------------------------------------------------------------------


def write_figures(rep: Reproduction, out: str | Path, dpi: int = 80) -> list[Path]:
    """The PNGs of :data:`FIGURES` in ``out``; returns their paths."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - optional dependency
        raise ImportError(
            "the figures need matplotlib; install the 'render' extra: pip install posc_env[render]"
        ) from None
    from scipy.integrate import cumulative_trapezoid

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = rep.scenario
    r0, rd = rep.undisturbed.rollout, rep.disturbed.rollout
    title = f"{rep.design.source} gains, {rep.feedback} feedback"
    paths = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        paths.append(p)

    def states(r: Any, name: str, what: str) -> None:
        fig, axes = plt.subplots(len(PLOTTED), 1, figsize=(7, 5.5), sharex=True)
        for ax, a in zip(axes, PLOTTED, strict=True):
            i = sc.agent_names.index(a)
            X = r.agent_state(i)
            for k in range(X.shape[1]):
                ax.plot(r.t, X[:, k], lw=1.2, label=f"$x_{{{i + 1},{k + 1}}}$")
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_ylabel(f"$x_{i + 1}$")
            ax.legend(loc="upper left", fontsize=8, ncol=3)
            ax.grid(alpha=0.3)
        axes[0].set_title(f"States of agents 1, 3, 5, {what} ({title})", fontsize=10)
        axes[-1].set_xlabel("t [s]")
        save(fig, name)

    states(r0, "fig2a_states.png", "$d = 0$")

    fig, axes = plt.subplots(1, 2, figsize=(9, 4), gridspec_kw={"width_ratios": [3, 2]})
    zoom = r0.t <= min(30.0, float(r0.t[-1]))
    for ax, mask, what in ((axes[0], slice(None), "whole run"), (axes[1], zoom, "first 30 s")):
        for i in range(sc.n_agents):
            ax.plot(r0.t[mask], r0.y[mask, i, 0], lw=1.0, label=f"$y_{{{i + 1}}}$")
        ax.plot(r0.t[mask], r0.y0[mask, 0], "k--", lw=1.5, label="$y_0$")
        ax.set_xlabel("t [s]")
        ax.set_title(what, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("output")
    axes[0].legend(fontsize=8, ncol=3)
    fig.suptitle(f"Outputs $y_i$ and pattern $y_0$, $d = 0$ ({title})", fontsize=10)
    save(fig, "fig2b_outputs.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    err = np.linalg.norm(r0.e, axis=2)
    for i, a in enumerate(sc.agent_names):
        ax.semilogy(
            r0.t, np.maximum(err[:, i], 1e-16), lw=1.0, label=a.replace("agent_", "$e_") + "$"
        )
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$|e_i(t)|$")
    ax.set_title(f"Tracking errors, $d = 0$ ({title})", fontsize=10)
    ax.legend(fontsize=8, ncol=4)
    ax.grid(alpha=0.3, which="both")
    save(fig, "fig2c_errors.png")

    states(rd, "fig3a_states.png", r"$d = |\sin(0.01t)|$")

    gamma = rep.design.gamma if rep.design.gamma is not None else 4.0
    d2 = cumulative_trapezoid((rd.d**2).sum(axis=1), rd.t, initial=0.0)
    ie = cumulative_trapezoid((rd.e**2).sum(axis=2), rd.t, axis=0, initial=0.0)
    ide = cumulative_trapezoid(((rd.e - r0.e) ** 2).sum(axis=2), rd.t, axis=0, initial=0.0)
    # Agents of one type have the same dynamics and nearly the same curves: one colour per type,
    # and within a type a line style and a marker of its own, the markers staggered along the
    # curve, so that no agent hides another.
    styles = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D")]
    look: dict[int, dict[str, Any]] = {}
    for g, members in enumerate(sc.agent_types()):
        for k, i in enumerate(members):
            ls, mk = styles[k % len(styles)]
            look[i] = {"color": f"C{g}", "ls": ls, "marker": mk, "type": g + 1, "k": k}
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.3))
    for ax, I, lab in (
        (axes[0], ie, r"$\int_0^t \|e_i\|^2$"),
        (axes[1], ide, r"$\int_0^t \|e_i - e_i^{d=0}\|^2$"),
    ):
        for i, a in enumerate(sc.agent_names):
            st = look[i]
            ax.plot(
                rd.t,
                I[:, i],
                lw=1.1,
                color=st["color"],
                ls=st["ls"],
                marker=st["marker"],
                ms=4,
                mfc="none",
                markevery=(0.02 + 0.04 * st["k"], 0.12),
                label=a.replace("agent_", "agent ") + f" (type {st['type']})",
            )
        ax.plot(
            rd.t,
            gamma**2 * d2,
            "k--",
            lw=1.5,
            label=rf"$\gamma^2\int_0^t\|d\|^2$, $\gamma={gamma:g}$",
        )
        ax.set_xlabel("t [s]")
        ax.set_title(lab, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(r"$\int_0^t \|e_i\|^2\,d\tau$  and  $\gamma^2 \int_0^t \|d\|^2\,d\tau$")
    axes[1].set_ylabel(r"$\int_0^t \|e_i - e_i^{d=0}\|^2\,d\tau$")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(rf"$L_2$ performance, $d = |\sin(0.01t)|$ ({title})", fontsize=10)
    save(fig, "fig3b_l2.png")
    return paths


# --- command line ---------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m posc_env.evaluation.reproduction``; returns the exit status."""
    p = argparse.ArgumentParser(
        prog="python -m posc_env.evaluation.reproduction",
        description="Reproduce the simulation section of Li, Tang & Li, Robust Positive "
        "Consensus for Heterogeneous Multi-agent Systems (Figs. 2-3 and the numbers behind them).",
    )
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--gains", choices=("published", "designed"), default="published")
    p.add_argument("--feedback", choices=("output", "state"), default="output")
    p.add_argument("--horizon", type=float, default=300.0, help="seconds (default 300)")
    p.add_argument("--x0", help="JSON file mapping agent name to initial state")
    p.add_argument("--seed", type=int, default=0, help="seed of the random initial states")
    p.add_argument("--sample-dt", type=float, default=SAMPLE_DT, help="sample spacing (s)")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    args = p.parse_args(argv)
    try:
        sc = paper()
        x0 = load_x0(args.x0, sc) if args.x0 else None
        rep = reproduce(
            args.gains,
            args.feedback,
            args.horizon,
            x0=x0,
            seed=args.seed,
            sample_dt=args.sample_dt,
            scenario=sc,
            quiet=args.quiet,
        )
    except ValueError as exc:  # ValidationError and DesignError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(report(rep))
    out = Path(args.out)
    paths = write_figures(rep, out)
    (out / "metrics.json").write_text(json.dumps(rep.metrics, indent=2) + "\n")
    print(f"\nWrote {out / 'metrics.json'} and {', '.join(q.name for q in paths)} to {out}/")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
