"""The study's PNG figures (Figs. 5-10 and the Table 2-3 bars), drawn from an :class:`~.analyse.Analysis`
into ``figures/`` of the output folder."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .analyse import APPROACH_LANE, PAPER, Analysis
from .plan import CONTROLLED, METHODS, ExperimentSizes

__all__ = ["draw_figures", "fig6_figure", "sweep_figure", "table_figure"]

#: Fig. 10's colour of vehicles 3, 6, 9 (indices 2, 5, 8)
_FIG10_COLOURS = {2: "gold", 5: "green", 8: "red"}
_LANE_COLOURS = {"G": "green", "y": "gold", "r": "red"}


def _figure(figsize: tuple[float, float], nrows: int = 1, ncols: int = 1, **kw: Any):
    """A matplotlib figure of its own (no pyplot state, no global backend) and its axes."""
    # imported here: matplotlib takes ~0.7 s to import and only drawing needs it
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def _save(fig, root: Path, name: str) -> str:
    fig.tight_layout()
    path = root / "figures" / name
    fig.savefig(path, dpi=110)
    return str(path.relative_to(root))


def draw_figures(root: Path, sizes: ExperimentSizes, an: Analysis) -> None:
    """Every figure the analysis has data for; records their paths in ``an.figures``."""
    (root / "figures").mkdir(exist_ok=True)
    if "fig5" in an.plots:
        an.figures["fig5"] = _fig5(root, an.plots["fig5"])
        an.figures["fig7"] = _fig7(root, an.plots["fig7"])
    if "sens" in an.plots:
        _fig8_fig9(root, sizes, an)
    if "fig10" in an.plots:
        an.figures["fig10"] = _fig10(root, sizes, an.plots["fig10"])
    fig6_figure(root, an)
    table_figure(root, an)
    if "sweep" in an.plots:
        an.figures["sweep"] = sweep_figure(root, an.plots["sweep"])


def _fig5(root: Path, plot: dict[str, Any]) -> str:
    tracks_by_method, kinds, t0 = plot["tracks"], plot["kinds"], plot["t0"]
    cz_len = plot["cz_length_m"]
    fig, axes = _figure((15, 8), 2, 3, sharex="row", sharey="row")
    for col, method in enumerate(METHODS):
        tracks = tracks_by_method.get(method)
        for row in range(2):
            ax = axes[row][col]
            if tracks is None:
                ax.set_title(f"{method}: run missing")
                continue
            t_end = t0
            for vid in sorted(tracks):
                tr = tracks[vid]
                keep = tr["d"] > (-150 if row == 0 else -30)
                t_end = max(t_end, float(tr["t"][keep][-1]) if keep.any() else t_end)
                ax.plot(tr["t"][keep] - t0, -tr["d"][keep], "-" if kinds.get(vid) == "CAV" else "--",
                        lw=1.2 if kinds.get(vid) == "CAV" else 1.0,
                        color="tab:blue" if kinds.get(vid) == "CAV" else "tab:orange")
            _signal_bar(ax, plot["signal"], t0, t_end)
            ax.axhline(-cz_len, color="grey", lw=0.6, ls=":")
            if row == 1:
                ax.set_ylim(-cz_len - 20, 30)
                ax.set_xlabel("time since the lead entered the CZ [s]")
            ax.set_title(f"{method}" + (" (control zone)" if row == 1 else " (overall)"))
            if col == 0:
                ax.set_ylabel("position relative to the stop line [m]")
    fig.suptitle(f"Fig. 5: platoon p{plot['platoon']} (seed {plot['seed']}), CAVs solid (blue), HDVs dashed "
                 "(orange); signal at the stop line")
    return _save(fig, root, "fig5_trajectories.png")


def _signal_bar(ax, program, t0: float, t_end: float) -> None:
    """Coloured segments at the stop line: green, yellow, red of the N approach."""
    for lo, hi, colour in program.intervals(APPROACH_LANE, t0, t_end):
        ax.plot([lo - t0, hi - t0], [0, 0], color=_LANE_COLOURS[colour], lw=4, solid_capstyle="butt")


def _fig7(root: Path, plot: dict[str, Any]) -> str:
    fig, axes = _figure((12, 9), 3, 2, sharex="col")
    for col, method in enumerate(CONTROLLED):
        s = plot["series"].get(method)
        if s is None:
            continue
        axes[0][col].plot(s["t"], s["speed"])
        axes[1][col].plot(s["t"], s["accel"])
        axes[2][col].plot(s["t"], s["fuel_l"])
        axes[0][col].set_title(f"{method}: vehicle {plot['number']} ({plot['vehicle']}, {plot['kind']})")
        axes[0][col].set_ylabel("speed [m/s]")
        axes[1][col].set_ylabel("acceleration [m/s²]")
        axes[2][col].set_ylabel("cumulative Akcelik fuel [L]")
        axes[2][col].set_xlabel("time since the lead entered the CZ [s]")
    fig.suptitle("Fig. 7: speed, acceleration and cumulative fuel in the CZ of one vehicle")
    return _save(fig, root, "fig7_vehicle6.png")


def _fig8_fig9(root: Path, sizes: ExperimentSizes, an: Analysis) -> None:
    fig8, fig9, series = an.json["fig8"], an.json["fig9"], an.plots["sens"]
    fig, ax = _figure((12, 4.5), 1, 2)
    for p in sizes.sens_ps:
        pts = fig8[f"{p:g}"]
        if pts:
            ax[0].errorbar([q["size"] for q in pts], [q["mean"] for q in pts], yerr=[q["std"] for q in pts],
                           marker="o", capsize=3, label=f"p = {p:g}")
        pts = fig9[f"{p:g}"]
        if pts:
            ax[1].errorbar([q["size"] for q in pts], [q["mean"] for q in pts], yerr=[q["std"] for q in pts],
                           marker="o", capsize=3, label=f"p = {p:g}")
    ax[0].set_xlabel("platoon size (vehicles)")
    ax[0].set_ylabel("mean CZ travel time of guided vehicles [s]")
    ax[0].set_title("Fig. 8 (1+n+1)")
    ax[1].set_xlabel("platoon size (vehicles)")
    ax[1].set_ylabel("std of guided vehicles' CZ speeds [m/s]")
    ax[1].set_title("Fig. 9 summary (1+n+1)")
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    an.figures["fig8"] = _save(fig, root, "fig8_fig9_summary.png")
    if not series:
        return
    fig, axes = _figure((5 * len(sizes.sens_ps), 4), 1, len(sizes.sens_ps), sharey=True, squeeze=False)
    for i, p in enumerate(sizes.sens_ps):
        for n in sizes.sens_sizes:
            if (p, n) in series:
                t, v = series[(p, n)]
                axes[0][i].plot(t, v, label=f"{n} vehicles")
        axes[0][i].set_title(f"p = {p:g}")
        axes[0][i].set_xlabel("time since the lead entered the CZ [s]")
        axes[0][i].legend()
        axes[0][i].grid(alpha=0.3)
    axes[0][0].set_ylabel("mean speed of guided vehicles in the CZ [m/s]")
    fig.suptitle("Fig. 9: mean speed of the guided vehicles of platoon 0 (1+n+1)")
    an.figures["fig9"] = _save(fig, root, "fig9_mean_speed.png")


def _fig10(root: Path, sizes: ExperimentSizes, plot: dict[str, Any]) -> str:
    panels = plot["panels"]
    fig, axes = _figure((5 * len(panels), 4), 1, len(panels), sharey=True, squeeze=False)
    for i, (cz, lines) in enumerate(panels):
        ax = axes[0][i]
        ax.set_title(f"CZ = {cz:g} m")
        if lines is None:
            ax.text(0.5, 0.5, "run failed", transform=ax.transAxes, ha="center")
            continue
        for ii, t, h in lines:
            ax.plot(t, h, color=_FIG10_COLOURS[ii], label=f"vehicle {ii + 1}")
        ax.axvline(0, color="grey", lw=0.6, ls=":")
        ax.set_xlabel("time since the lead entered the CZ [s]")
        ax.legend()
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("headway to the vehicle ahead [m]")
    fig.suptitle(f"Fig. 10: headways of vehicles 3, 6, 9 of platoon {plot['platoon']} (1+n+1, seed "
                 f"{sizes.cz_seed})")
    return _save(fig, root, "fig10_cz_length.png")


def fig6_figure(root: Path, an: Analysis) -> None:
    fig6 = an.json.get("fig6_spread") or {}
    if not any(fig6.values()):
        return
    fig, ax = _figure((6, 4.5))
    for method in METHODS:
        pts = fig6.get(method) or []
        if pts:
            ax.errorbar([q["green_s"] for q in pts], [q["mean"] for q in pts], yerr=[q["std"] for q in pts],
                        marker="o", capsize=3, label=method)
    ax.set_xlabel("green duration [s]")
    ax.set_ylabel("maximum vehicles passed in one green")
    ax.set_title("Fig. 6")
    ax.legend()
    ax.grid(alpha=0.3)
    an.figures["fig6"] = _save(fig, root, "fig6_green.png")


def table_figure(root: Path, an: Analysis) -> None:
    """Bars of Table 2 (ours with std over seeds, beside the paper's)."""
    fig, axes = _figure((16, 4), 1, 4)
    labels = [("travel_time_s", "CZ travel time [s]"), ("headway_m", "headway [m]"), ("idling_s", "idling [s]")]
    x = np.arange(len(METHODS))
    for ax, (key, title) in zip(axes, labels):
        ours = [an.json["table2_spread"][m][key]["mean"] or 0 for m in METHODS]
        err = [an.json["table2_spread"][m][key]["std"] or 0 for m in METHODS]
        paper = [PAPER["table2"][m][key] for m in METHODS]
        ax.bar(x - 0.2, ours, 0.4, yerr=err, capsize=3, label="ours (SUMO)")
        ax.bar(x + 0.2, paper, 0.4, label="paper")
        ax.set_xticks(x, METHODS)
        ax.set_title(f"Table 2: {title}")
    ax = axes[3]
    x = np.arange(len(CONTROLLED))
    ours = [an.json["table3"][m]["fuel_l"]["mean"] or 0 for m in CONTROLLED]
    err = [an.json["table3"][m]["fuel_l"]["std"] or 0 for m in CONTROLLED]
    ax.bar(x - 0.2, ours, 0.4, yerr=err, capsize=3, label="ours (Akcelik, CZ)")
    ax.bar(x + 0.2, [PAPER["table3"][m]["fuel_l_mean"] for m in CONTROLLED], 0.4, label="paper")
    ax.set_xticks(x, CONTROLLED)
    ax.set_title("Table 3: mean fuel per vehicle [L]")
    for a in axes:
        a.legend(fontsize=8)
    an.figures["tables"] = _save(fig, root, "tables.png")


def sweep_figure(root: Path, plot: dict[str, Any]) -> str:
    """CZ time, idling and fuel over the same span against the arrival phase, one line per row, with the
    seeds' min-max as error bars."""
    phases = np.asarray(plot["phases"], float)
    panels = [("travel_time_s", "mean CZ time [s]"), ("idling_s", "mean idling [s]"),
              ("fuel_span_l", "Akcelik fuel, CZ + span [L]")]
    fig, axes = _figure((16, 4.5), 1, len(panels))
    for ax, (key, label) in zip(axes, panels):
        for i, (row, entries) in enumerate(plot["by_row"].items()):
            mean = np.array([e[key]["mean"] if e[key]["mean"] is not None else np.nan for e in entries], float)
            lo = np.array([e[key]["min"] if e[key]["min"] is not None else np.nan for e in entries], float)
            hi = np.array([e[key]["max"] if e[key]["max"] is not None else np.nan for e in entries], float)
            ax.errorbar(phases + 0.3 * (i - 2), mean, yerr=[mean - lo, hi - mean], marker="o", ms=3, capsize=2,
                        lw=1, label=row)
        ax.axvspan(0, 30, color="green", alpha=0.08)
        ax.axvspan(30, 33, color="gold", alpha=0.15)
        ax.set_xlabel("lead's CZ entry, s into the 70 s cycle (NS green 0-30 s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Phase sweep: mean over seeds, bars = min/max over seeds")
    return _save(fig, root, "phase_sweep.png")
