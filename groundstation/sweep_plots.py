"""Plots of a sweep, from its groups (``groundstation.sweep.aggregate``) alone.

* ``fig11_incremental_error.png``: the paper's Fig. 11, incremental tracking error percentage
  (definition in groundstation.sweep and docs/results.md) against the target's speed, Frenet
  on (solid) and off (dashed), one colour per wind speed, one panel per trajectory.
* ``rms_vs_speed.png``: the RMS tracking error behind it, in metres (mean over the seeds,
  bars = sample std).
* ``error_vs_wind.png``: Fig. 10's question: RMS tracking error against the wind speed, one
  colour per target speed.
* ``in_view_vs_speed.png``: the percentage of camera frames in which the target was detected.

Only steady-wind groups (no gust) without parameter overrides are drawn: the grid of the
sweep command. A red x at the top of a panel marks a scenario with flights that lost the
target (left TRACK early; they are left out of the means; results.csv has their errors).
"""
from __future__ import annotations

import os

__all__ = ["make_sweep_plots"]

_WIND_COLOURS = ("#1f77b4", "#2ca02c", "#ff7f0e", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
_STYLES = {"on": "-", "off": "--"}


def _grid(groups):
    return [g for g in groups if not g.get("gust_mps") and not g.get("params")]


def _setup():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _panels(plt, trajectories, title):
    n = max(1, len(trajectories))
    fig, axes = plt.subplots(1, n, figsize=(max(7.0, 5.2 * n) + 2.6, 4.2), squeeze=False, sharey=True)
    fig.suptitle(title, fontsize=11)
    return fig, list(axes[0])


def _save(fig, out_dir, name) -> str:
    path = os.path.join(out_dir, name)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


def _mark_failures(ax, xs):
    import matplotlib.transforms as mtransforms
    if xs:
        trans = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
        ax.plot(xs, [0.97] * len(xs), "x", color="red", transform=trans, ms=7, mew=2, label="target lost (flights left out)")


def _lines(ax, groups, x_key, y_key, colour_key, err_key=None, colour_fmt="wind {:g} m/s"):
    values = sorted({g[colour_key] for g in groups})
    failed_x = []
    for i, c in enumerate(values):
        for frenet in ("on", "off"):
            gs = sorted((g for g in groups if g[colour_key] == c and g["frenet"] == frenet), key=lambda g: g[x_key])
            failed_x += [g[x_key] for g in gs if g["lost"]]
            gs = [g for g in gs if g.get(y_key) is not None]
            if not gs:
                continue
            xs = [g[x_key] for g in gs]
            ys = [g[y_key] for g in gs]
            kw = dict(color=_WIND_COLOURS[i % len(_WIND_COLOURS)], linestyle=_STYLES[frenet], marker="o", ms=4,
                      label=f"{colour_fmt.format(c)}, Frenet {frenet}")
            if err_key:
                ax.errorbar(xs, ys, yerr=[g.get(err_key) or 0.0 for g in gs], capsize=2, **kw)
            else:
                ax.plot(xs, ys, **kw)
    _mark_failures(ax, sorted(set(failed_x)))


def make_sweep_plots(out_dir: str, rows, groups) -> list[str]:
    """Write the four PNGs into ``out_dir``; returns their paths (none without moving targets)."""
    grid = _grid(groups)
    moving = [g for g in grid if g["speed_mps"] and g["speed_mps"] > 0]
    if not grid:
        return []
    plt = _setup()
    trajs = sorted({g["trajectory"] for g in grid})
    files = []
    specs = (
        ("fig11_incremental_error.png", "Incremental tracking error percentage vs target speed (cf. paper Fig. 11)",
         "speed_mps", "ite_pct", "wind_mps", None, "target speed [m/s]", "incremental tracking error [%]", moving),
        ("rms_vs_speed.png", "RMS tracking error vs target speed", "speed_mps", "rms_m_mean", "wind_mps",
         "rms_m_std", "target speed [m/s]", "RMS horizontal error [m]", moving),
        ("in_view_vs_speed.png", "Target in view vs target speed", "speed_mps", "in_view_pct_mean", "wind_mps",
         None, "target speed [m/s]", "frames with the target detected [%]", moving),
        ("error_vs_wind.png", "RMS tracking error vs wind speed (cf. paper Fig. 10)", "wind_mps", "rms_m_mean",
         "speed_mps", "rms_m_std", "wind speed [m/s]", "RMS horizontal error [m]", grid),
    )
    for name, title, x_key, y_key, colour_key, err_key, xlabel, ylabel, subset in specs:
        if not subset:
            continue
        fig, axes = _panels(plt, trajs, title)
        for ax, traj in zip(axes, trajs):
            gs = [g for g in subset if g["trajectory"] == traj]
            _lines(ax, gs, x_key, y_key, colour_key, err_key,
                   "target {:g} m/s" if colour_key == "speed_mps" else "wind {:g} m/s")
            ax.set_title(traj)
            ax.set_xlabel(xlabel)
            ax.grid(True, alpha=0.3)
            if y_key == "ite_pct":
                ax.axhline(0.0, color="black", lw=0.8)
        axes[0].set_ylabel(ylabel)
        handles, labels = axes[-1].get_legend_handles_labels()
        if handles:
            uniq = dict(zip(labels, handles))
            axes[-1].legend(uniq.values(), uniq.keys(), fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
        files.append(_save(fig, out_dir, name))
    return files


# --- tables for docs/results.md ---------------------------------------------------------------

def _fmt(x, nd=3, unit=""):
    return "-" if x is None else f"{x:.{nd}f}{unit}"


def _cell(g):
    if g is None:
        return "-"
    if g["rms_m_mean"] is None:
        return f"lost {g['lost']}/{g['flights']}"
    text = f"{g['rms_m_mean']:.3f} ({g['in_view_pct_mean']:.1f} %)"
    if g["lost"]:
        text += f" lost {g['lost']}/{g['flights']}"
    return text


def results_tables(summary: dict) -> str:
    """Markdown tables of a sweep's summary.json (the ones docs/results.md shows)."""
    groups = _grid(summary["groups"])
    out = []
    out.append("### Quality targets\n")
    out.append("| target | trajectory | flights | worst RMS [m] | mean RMS [m] | worst in view [%] | loss events | lost | result |")
    out.append("|---|---|---|---|---|---|---|---|---|")
    for t in summary["targets"]:
        out.append(f"| {t['requirement']} | {t['trajectory']} | {t['flights']} | {_fmt(t['rms_m_worst'])} | "
                   f"{_fmt(t['rms_m_mean'])} | {_fmt(t['in_view_pct_worst'], 2)} | {t['loss_events']} | "
                   f"{t.get('lost', 0)} | {'**pass**' if t['passed'] else '**FAIL**'} |")
    winds = sorted({g["wind_mps"] for g in groups})
    speeds = sorted({g["speed_mps"] for g in groups})
    by = {(g["trajectory"], g["speed_mps"], g["wind_mps"], g["frenet"]): g for g in groups}
    for traj in sorted({g["trajectory"] for g in groups}):
        out.append(f"\n### {traj}: mean RMS tracking error [m] (mean in view) over the seeds\n")
        out.append("| speed [m/s] | Frenet | " + " | ".join(f"wind {w:g} m/s" for w in winds) + " |")
        out.append("|---|---|" + "---|" * len(winds))
        for v in speeds:
            for f in ("on", "off"):
                if not any((traj, v, w, f) in by for w in winds):
                    continue
                out.append(f"| {v:g} | {f} | " + " | ".join(_cell(by.get((traj, v, w, f))) for w in winds) + " |")
    out.append("\n### Frenet on against off (change of the mean RMS; negative = Frenet better)\n")
    out.append("| trajectory | speed [m/s] | " + " | ".join(f"wind {w:g}: on / off [m], change" for w in winds) + " |")
    out.append("|---|---|" + "---|" * len(winds))
    comp = {(c["trajectory"], c["speed_mps"], c["wind_mps"]): c for c in summary["frenet_comparison"]
            if not c["gust_mps"]}
    for traj in sorted({g["trajectory"] for g in groups}):
        for v in speeds:
            cells = []
            for w in winds:
                c = comp.get((traj, v, w))
                if c is None:
                    cells.append("-")
                else:
                    ch = "-" if c["rms_change_pct"] is None else f"{c['rms_change_pct']:+.0f} %"
                    cells.append(f"{_fmt(c['rms_on_m'])} / {_fmt(c['rms_off_m'])}, {ch}")
            if any(c != "-" for c in cells):
                out.append(f"| {traj} | {v:g} | " + " | ".join(cells) + " |")
    out.append("\n### Incremental tracking error percentage (ITE %, baseline: Frenet off at the slowest speed)\n")
    out.append("| trajectory | speed [m/s] | " + " | ".join(f"wind {w:g}: on / off" for w in winds) + " |")
    out.append("|---|---|" + "---|" * len(winds))
    for traj in sorted({g["trajectory"] for g in groups}):
        for v in speeds:
            cells = []
            for w in winds:
                on, off = by.get((traj, v, w, "on")), by.get((traj, v, w, "off"))
                fmt = lambda g: "-" if g is None or g["ite_pct"] is None else f"{g['ite_pct']:+.0f}"
                cells.append(f"{fmt(on)} / {fmt(off)}")
            out.append(f"| {traj} | {v:g} | " + " | ".join(cells) + " |")
    out.append("\n### The paper's claim: Frenet improves tracking from 0.5 to 1 m/s\n")
    out.append("| trajectory | wind [m/s] | change of the mean RMS with Frenet, per speed (verdict) | claim |")
    out.append("|---|---|---|---|")
    for c in summary["paper_claim_frenet_0.5_to_1"]:
        ch = ", ".join(f"{s['speed_mps']:g} m/s: " + (f"{s['rms_change_pct']:+.0f} %" if s["rms_change_pct"] is not None
                                                        else "-") + f" ({s['verdict']})" for s in c["speeds"])
        out.append(f"| {c['trajectory']} | {c['wind_mps']:g} | {ch} | {c['holds']} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    # python -m groundstation.sweep_plots DIR: the statistics again from DIR/results.csv, the
    # plots redrawn, the tables printed (summary.json is left as the sweep wrote it)
    import sys

    from .sweep import RESULTS, read_results, summarize

    if len(sys.argv) != 2:
        sys.exit("usage: python -m groundstation.sweep_plots SWEEP_DIR")
    folder = sys.argv[1]
    rows = read_results(os.path.join(folder, RESULTS))
    summary = summarize(rows, {}, {})
    for path in make_sweep_plots(folder, rows, summary["groups"]):
        print("wrote", path, file=sys.stderr)
    print(results_tables(summary), end="")
