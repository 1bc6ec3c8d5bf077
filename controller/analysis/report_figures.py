"""The report's plots (matplotlib, Agg backend): bars of the per-run values over seeds, vehicles passed
per green phase, time-space trajectories. Every plot is written as a PNG without a software tag, so the
same numbers give the same file."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

from controller.analysis.report_values import method_rank
from controller.runs.run_folder import Run, is_number
from sumo_scenarios.signal_program import SignalProgram

__all__ = ["plot_metric_bars", "plot_green", "plot_trajectories", "safe_name"]


def safe_name(text: str) -> str:
    """``text`` as a file-name part (the demand in ``passed_per_green__<demand>.png``)."""
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", text)


def _pyplot():
    # matplotlib is imported here, not at the top: importing pyplot costs about a second (measured 1.4 s),
    # which --help, the error exits and the runs without plots should not pay; Agg is chosen only then.
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    plt.rcParams["svg.hashsalt"] = "report"
    return plt


_PNG_META = {"Software": None}
_METHOD_COLOURS = {"none": "#7f7f7f", "1+n": "#1f77b4", "1+n+1": "#d62728", "glosa": "#2ca02c"}


def _colour(method: str, i: int) -> str:
    other = ("#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf", "#ff7f0e")
    return _METHOD_COLOURS.get(method, other[i % len(other)])


def _bar_panel(ax, summary: Sequence[Mapping[str, Any]], values: Mapping[tuple, Mapping[str, Any]],
               runs: Sequence[Run], name: str, ylabel: str) -> None:
    demands = sorted({r["demand"] for r in summary})
    methods = sorted({r["method"] for r in summary}, key=method_rank)
    width = 0.8 / max(1, len(methods))
    for j, method in enumerate(methods):
        for i, demand in enumerate(demands):
            row = next((r for r in summary if r["demand"] == demand and r["method"] == method), None)
            if row is None or not row[f"{name}_seeds"]:
                continue
            x = i - 0.4 + width * (j + 0.5)
            std = row[f"{name}_std"]
            ax.bar(x, row[f"{name}_mean"], width * 0.9, color=_colour(method, j), label=method,
                   yerr=std if std is not None else None, capsize=3, alpha=0.85)
            pts = [values[r.uid][name] for r in runs if r.key == (demand, method)
                   and is_number(values[r.uid][name])]
            ax.plot([x] * len(pts), pts, "k.", ms=4)
    ax.set_xticks(range(len(demands)))
    ax.set_xticklabels(demands)
    ax.set_ylabel(ylabel)
    ax.grid(axis="y", alpha=0.3)
    lo, hi = ax.get_ylim()
    if hi > 0:
        ax.set_ylim(min(lo, 0), hi * 1.2)  # room for the legend
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, Any] = {}
    for hd, lb in zip(handles, labels):
        seen.setdefault(lb, hd)
    if seen:
        ax.legend(seen.values(), seen.keys(), fontsize=8, loc="upper right", ncol=min(4, len(seen)))


def plot_metric_bars(out: Path, fname: str, panels: Sequence[tuple[str, str]], title: str,
                      summary, values, runs) -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for ax, (name, ylabel) in zip(axes[0], panels):
        _bar_panel(ax, summary, values, runs, name, ylabel)
    fig.suptitle(title + " (bars: mean over seeds, whiskers: std, dots: seeds)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / fname, dpi=110, metadata=_PNG_META)
    plt.close(fig)
    return fname


def plot_green(out: Path, demand: str, table: Mapping[tuple[str, str, int], list[int]],
                methods: Sequence[str], approaches: Sequence[str]) -> str:
    plt = _pyplot()
    n = len(approaches)
    cols = 2 if n > 1 else 1
    rows_n = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(6 * cols, 3.2 * rows_n), squeeze=False)
    width = 0.8 / max(1, len(methods))
    for k, lane in enumerate(approaches):
        ax = axes[k // cols][k % cols]
        cycles = sorted({c for (m, a, c) in table if a == lane})
        for j, method in enumerate(methods):
            xs, ys, lo, hi = [], [], [], []
            for i, c in enumerate(cycles):
                vals = table.get((method, lane, c))
                if not vals:
                    continue
                mean = math.fsum(vals) / len(vals)
                xs.append(i - 0.4 + width * (j + 0.5))
                ys.append(mean)
                lo.append(mean - min(vals))
                hi.append(max(vals) - mean)
            if xs:
                ax.bar(xs, ys, width * 0.9, color=_colour(method, j), label=method, yerr=[lo, hi], capsize=2,
                       alpha=0.85)
        ax.set_xticks(range(len(cycles)))
        ax.set_xticklabels([str(c) for c in cycles])
        lo, hi = ax.get_ylim()
        if hi > 0:
            ax.set_ylim(min(lo, 0), hi * 1.2)
        ax.set_title(lane, fontsize=9)
        ax.set_xlabel("cycle")
        ax.set_ylabel("vehicles passed")
        ax.grid(axis="y", alpha=0.3)
        if k == 0:
            ax.legend(fontsize=8, loc="upper right", ncol=min(4, len(methods)))
    for k in range(n, rows_n * cols):
        axes[k // cols][k % cols].axis("off")
    fig.suptitle(f"Vehicles passed per green phase, {demand} (mean over seeds, whiskers: min-max)", fontsize=10)
    fig.tight_layout()
    fname = f"passed_per_green__{safe_name(demand)}.png"
    fig.savefig(out / fname, dpi=110, metadata=_PNG_META)
    plt.close(fig)
    return fname


def plot_trajectories(out: Path, demand: str, panels: Sequence[tuple[Run, dict]], lane: str,
                       window: tuple[float, float], cz_len: float, oz_len: float,
                       prog: SignalProgram | None) -> str:
    plt = _pyplot()
    n = len(panels)
    fig, axes = plt.subplots(2, n, figsize=(max(7.0, 5.5 * n), 7.8), squeeze=False, sharex="col")
    t0, t1 = window
    for j, (run, traj) in enumerate(panels):
        kinds = {r["id"]: r["kind"] for r in run.vehicles}
        for row, ax in enumerate((axes[0][j], axes[1][j])):
            for vid in sorted(traj):
                ts, xs = traj[vid]
                cav = kinds.get(vid, "HDV") == "CAV"
                ax.plot(ts, xs, "-" if cav else "--", color="#1f77b4" if cav else "#ff7f0e", lw=0.9)
            if prog is not None:
                for a, b, col in prog.intervals(lane, t0, t1):
                    ax.plot([a, b], [0, 0], color={"G": "#2ca02c", "y": "#ffbf00", "r": "#d62728"}[col], lw=3,
                            solid_capstyle="butt", zorder=1)
            ax.axhline(-cz_len, color="k", lw=0.6, ls=":")
            if row == 0 and oz_len > 0:
                ax.axhline(-(cz_len + oz_len), color="k", lw=0.6, ls=":")
            ax.set_xlim(t0, t1)
            ax.grid(alpha=0.3)
            if row == 1:
                ax.set_ylim(-cz_len - 20, 30)
                ax.set_xlabel("time [s]")
            else:
                ax.set_ylim(-(cz_len + oz_len) - 150, 100)
                ax.set_title(f"{run.method} (seed {run.seed})", fontsize=10)
            if j == 0:
                ax.set_ylabel("x = -(distance to stop line) [m]" if row == 0 else "CZ: x [m]")
    handles = [plt.Line2D([], [], color="#1f77b4", ls="-", label="CAV"),
               plt.Line2D([], [], color="#ff7f0e", ls="--", label="HDV")]
    axes[0][0].legend(handles=handles, fontsize=8, loc="lower right")
    fig.suptitle(f"Time-space trajectories, {demand}, approach {lane}, t = {t0:g}-{t1:g} s\n"
                 f"(dotted: CZ/OZ start; bar at x = 0: signal state)", fontsize=10)
    fig.tight_layout()
    fname = f"trajectories__{safe_name(demand)}.png"
    fig.savefig(out / fname, dpi=110, metadata=_PNG_META)
    plt.close(fig)
    return fname
