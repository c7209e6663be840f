"""Pictures of an episode: the communication graph with its active edges, and y_i(t) vs y0(t).

matplotlib is imported here only, when an env renders; without it the error names the extra.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .scenario import Scenario
from .validation import Array


def _matplotlib() -> Any:
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("rendering needs matplotlib: pip install 'posc_env[render]'") from exc
    return matplotlib


def node_positions(n: int) -> Array:
    """Agents on a circle, agent 0 at the top, clockwise."""
    ang = np.pi / 2 - 2 * np.pi * np.arange(n) / n
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


class Renderer:
    """Draws frames for one env; ``human=True`` shows them in a pyplot window."""

    def __init__(self, scenario: Scenario, human: bool = False) -> None:
        mpl = _matplotlib()
        self.scenario = scenario
        self.human = human
        if human:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(9, 4), dpi=80)
            self._interactive = mpl.get_backend().lower() not in (
                "agg",
                "pdf",
                "svg",
                "ps",
                "cairo",
                "template",
            )
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(9, 4), dpi=80)
            FigureCanvasAgg(self.fig)
        self.ax_graph = self.fig.add_axes((0.01, 0.05, 0.33, 0.88))
        self.ax_out = self.fig.add_axes((0.42, 0.13, 0.55, 0.78))
        self.pos = node_positions(scenario.n_agents)
        self.all_edges = sorted({e for g in scenario.graphs for e in g.edges})

    def draw(self, history: list[tuple[float, dict[str, Any]]], graph: int) -> Array:
        sc = self.scenario
        ax = self.ax_graph
        ax.clear()
        active = set(sc.graphs[graph].edges)
        for i, j in self.all_edges:
            on = (i, j) in active
            ax.plot(
                *self.pos[[i, j]].T,
                color="tab:blue" if on else "0.85",
                lw=2.0 if on else 1.0,
                ls="-" if on else "--",
                zorder=1,
            )
        ax.scatter(*self.pos.T, s=380, c="white", edgecolors="k", zorder=2)
        for k, p in enumerate(self.pos):
            ax.text(*p, str(k + 1), ha="center", va="center", fontsize=9, zorder=3)
        ax.set_title(f"graph G{graph + 1} active", fontsize=10)
        ax.set_xlim(-1.3, 1.3)
        ax.set_ylim(-1.3, 1.3)
        ax.set_aspect("equal")
        ax.axis("off")

        ax = self.ax_out
        ax.clear()
        if history:
            t = np.array([h[0] for h in history])
            names = sc.agent_names
            y = np.array([[h[1][a]["y"][0] for a in names] for h in history])
            y0 = np.array([h[1][names[0]]["y0"][0] for h in history])
            lines = ax.plot(t, y, lw=1.0)
            if len(names) <= 10:
                for line, name in zip(lines, names, strict=True):
                    line.set_label(name.replace("agent_", "y_"))
            ax.plot(t, y0, "k--", lw=1.5, label="y0(t)")
            ax.legend(loc="lower right", fontsize=7, ncol=3)
            ax.set_title(f"outputs y_i (first component), t = {t[-1]:.2f} s", fontsize=10)
        ax.set_xlabel("t [s]")
        self.fig.canvas.draw()
        if self.human:
            if self._interactive:
                self._plt.pause(1e-3)
        buf = np.asarray(self.fig.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[..., :3])

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)
