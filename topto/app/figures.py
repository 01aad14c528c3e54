"""Figures of a run directory (matplotlib, PNG), drawn from its files alone.

``topto plan`` draws them at the end of a run; ``topto report DIR`` draws them again.

- ``phase_plane.png``: the maximum-velocity curve and the infeasible states above it, the
  states marked in step 2, step 1's trajectory (dashed, on top), the runs between (thin)
  and the final trajectory, and the baselines';
- ``torques.png``: |τ|/τmax of every joint against time, one column per run shown (step 1,
  the final run, the NI-like / toppra / copp baselines when run; paper Figs. 8–9), the limit at 1,
  the samples over it marked, and a last row zoomed on each column's worst joint;
- ``convergence.png``: for a learner of episodes, the trajectory time of step 1's
  successful episodes against the episode (paper Fig. 7); for a learner that finds step 1
  in one pass, the loop's convergence (what ``interactions.png`` shows);
- ``interactions.png``: T, the highest |τ|/τmax and the samples over a limit against the
  run on the plant.
"""

from __future__ import annotations

import json
import os

import numpy as np

from topto.core.errors import ConfigError

__all__ = ["draw_figures", "read_table", "read_run_summary", "torque_ratios", "FIGURES", "integer_axis",
           "plain_axis"]

FIGURES = ("phase_plane.png", "torques.png", "convergence.png", "interactions.png")
#: Fewer rows of history than this: a one-pass learner (one result), whose episode plot would be a dot.
_EPISODIC = 2
#: Half width of the zoom on a worst joint, as a share of its run's duration.
_ZOOM = 0.04
_OVER = "#d62728"


def read_table(path: str) -> dict[str, np.ndarray] | None:
    """A run-directory CSV as columns (empty columns for a file with only a header; None if
    the file is missing, as in a run directory of an older topto: that layer is left out)."""
    if not os.path.isfile(path):
        return None
    with open(path, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
        body = f.read().strip()
    if not body:
        return {name: np.zeros(0) for name in header}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, k] for k, name in enumerate(header)}


def torque_ratios(measured: dict[str, np.ndarray], summary: dict) -> np.ndarray:
    """|τ|/τmax of a measurement table's ``tau_<joint>`` columns, ``(K, dof)`` in joint order."""
    limits = np.asarray(summary["limits"]["torque"], dtype=float)
    return np.abs(np.column_stack([measured[f"tau_{j}"] for j in summary["joint_names"]])) / limits


def integer_axis(axis) -> None:
    """Ticks on whole numbers only (runs, cases): no "0.5 runs"."""
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def plain_axis(axis) -> None:
    """Tick labels as the values themselves: no offset ("+9.9e-1") nor scientific factor."""
    from matplotlib.ticker import ScalarFormatter

    formatter = ScalarFormatter(useOffset=False)
    formatter.set_scientific(False)
    axis.set_major_formatter(formatter)


def read_run_summary(run_dir: str) -> dict:
    """``summary.json`` of ``run_dir`` (ConfigError if there is none: not a run directory)."""
    summary_file = os.path.join(run_dir, "summary.json")
    if not os.path.isfile(summary_file):
        raise ConfigError(f"{run_dir} is not a run directory (no summary.json)")
    with open(summary_file, encoding="utf-8") as f:
        return json.load(f)


def draw_figures(run_dir: str, summary: dict | None = None) -> list[str]:
    """Draw every figure of ``run_dir`` into it (from ``summary``, its ``summary.json`` if
    already read); return the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if summary is None:
        summary = read_run_summary(run_dir)
    runs = summary.get("interactions") or []
    folders = [os.path.join(run_dir, "interactions", f"{r['k']:03d}") for r in runs]
    baselines = {name: os.path.join(run_dir, "baselines", name) for name in (summary.get("baselines") or {})
                 if os.path.isdir(os.path.join(run_dir, "baselines", name))}
    before = set(plt.get_fignums())
    try:
        written = [_save(_phase_plane(plt, run_dir, summary, runs, folders, baselines), run_dir, "phase_plane.png"),
                   _save(_torques(plt, summary, runs, folders, baselines), run_dir, "torques.png")]
        history = read_table(os.path.join(run_dir, "learning_history.csv"))
        written.append(_save(_convergence(plt, summary, history, runs), run_dir, "convergence.png"))
        written.append(_save(_loop(plt, runs, "interaction history"), run_dir, "interactions.png"))
    finally:
        # A damaged file raises while a figure is half drawn: close it (only ours, not the caller's).
        for number in set(plt.get_fignums()) - before:
            plt.close(number)
    return written


def _convergence(plt, summary, history, runs):
    """Step 1's episodes (paper Fig. 7); for a learner with no history of them, the loop's."""
    if history is not None and history["episode"].size >= _EPISODIC:
        return _episodes(plt, summary, history)
    return _loop(plt, runs, f"{summary['learner']} records one result for step 1 "
                            f"({_episode_count(history)}), no history: the loop's convergence instead")


def _episode_count(history) -> str:
    if history is None or not history["episode"].size:
        return "no episodes"
    n = int(history["episode"][-1])
    return f"after {n} episode{'s' if n != 1 else ''}"


def _phase_plane(plt, run_dir, summary, runs, folders, baselines):
    fig, ax = plt.subplots(figsize=(8, 5.6))
    mvc = read_table(os.path.join(run_dir, "mvc.csv"))
    top = None
    if mvc is not None:
        finite = np.isfinite(mvc["sd"])
        ax.plot(mvc["s"][finite], mvc["sd"][finite], color="0.3", lw=1, label="maximum-velocity curve (kinematic)")
        top = np.nanmax(mvc["sd"][finite]) if finite.any() else None
        if top is not None:
            ax.fill_between(mvc["s"], np.where(finite, mvc["sd"], 1.1 * top), 1.1 * top, color="0.9",
                            label="infeasible states (above the MVC)")
    marked = [m for m in (read_table(os.path.join(f, "marked.csv")) for f in folders) if m is not None]
    ms = np.concatenate([m["s"] for m in marked]) if marked else np.zeros(0)
    if ms.size:
        ax.scatter(ms, np.concatenate([m["sd"] for m in marked]), s=8, color=_OVER, marker="x",
                   label=f"marked states ({ms.size})", zorder=5)
    for n, folder in enumerate(folders[1:-1], start=1):       # the runs between: thin, behind
        traj = read_table(os.path.join(folder, "trajectory.csv"))
        ax.plot(traj["s"], traj["sd"], color="0.55", lw=0.7, zorder=2,
                label=f"runs 1–{len(folders) - 2}" if n == 1 else None)
    if len(folders) > 1:
        traj = read_table(os.path.join(folders[-1], "trajectory.csv"))
        ax.plot(traj["s"], traj["sd"], color="tab:green", lw=2.2, zorder=3,
                label=f"final (run {runs[-1]['k']}), T = {runs[-1]['T']:.4f} s")
    if folders:                                               # step 1 dashed on top: never hidden
        traj = read_table(os.path.join(folders[0], "trajectory.csv"))
        ax.plot(traj["s"], traj["sd"], color="tab:blue", lw=1.3, ls=(0, (5, 3)), zorder=4,
                label=f"step 1 (run 0), T = {runs[0]['T']:.4f} s")
    for name, folder in baselines.items():
        traj = read_table(os.path.join(folder, "trajectory.csv"))
        ax.plot(traj["s"], traj["sd"], lw=1, ls="-.", zorder=3,
                label=f"{name}, T = {summary['baselines'][name]['T']:.4f} s")
    ax.set_xlabel("s [-]")
    ax.set_ylabel("ṡ [1/s]")
    ax.set_xlim(0, 1)
    if top is not None:
        ax.set_ylim(0, 1.1 * top)
    ax.set_title(f"phase plane — {summary['robot']} / {summary['path']} / {summary['plant']}")
    # Below the axes: a legend inside would cover the curves it names.
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    return fig


def _torques(plt, summary, runs, folders, baselines):
    names = summary["joint_names"]
    # Each column's count is the run's own (judged with --torque-margin and --torque-filter, as
    # summary.json counts it); the red marks are the samples over τmax itself.
    series = []
    if folders:
        series.append((f"step 1 (run 0), T = {runs[0]['T']:.3f} s", runs[0]["violations"],
                       os.path.join(folders[0], "measurement.csv")))
    if len(folders) > 1:
        series.append((f"final (run {runs[-1]['k']}), T = {runs[-1]['T']:.3f} s", runs[-1]["violations"],
                       os.path.join(folders[-1], "measurement.csv")))
    for name in ("ni", "toppra", "copp"):
        if name in baselines:
            series.append((f"{name} baseline", summary["baselines"][name].get("violations"),
                           os.path.join(baselines[name], "measurement.csv")))
    tables = [(f"{label}\n{'–' if count is None else count} samples over a limit", read_table(file))
              for label, count, file in series]
    tables = [(label, m) for label, m in tables if m is not None and m["t"].size]
    ratios = [torque_ratios(m, summary) for _, m in tables]
    peak = max([1.0] + [float(r.max()) for r in ratios])
    cols = max(1, len(tables))
    fig = plt.figure(figsize=(4.2 * cols + 0.8, 1.0 * len(names) + 3.2), layout="constrained")
    joints_part, zoom_part = fig.subfigures(2, 1, height_ratios=[len(names), 1.9])
    axes = np.vstack([joints_part.subplots(len(names), cols, squeeze=False, sharex="col", sharey=True),
                      zoom_part.subplots(1, cols, squeeze=False)])
    for c, ((label, m), ratio) in enumerate(zip(tables, ratios, strict=True)):
        over = ratio > 1.0
        for j, joint in enumerate(names):
            ax = axes[j, c]
            ax.plot(m["t"], ratio[:, j], lw=0.7, color="tab:blue")
            ax.scatter(m["t"][over[:, j]], ratio[over[:, j], j], s=5, color=_OVER, zorder=3)
            ax.axhline(1.0, color=_OVER, lw=0.8, ls="--")
            ax.set_ylim(0, 1.05 * peak)
            ax.set_xlim(0, m["t"][-1])
            ax.tick_params(labelsize=7)
            if c == 0:
                ax.set_ylabel(joint, fontsize=8)
        axes[0, c].set_title(label, fontsize=8)
        axes[len(names) - 1, c].set_xlabel("t [s]", fontsize=8)
        # The zoom: the worst joint of this run, around its highest sample.
        j = int(np.argmax(ratio.max(axis=0)))
        i = int(np.argmax(ratio[:, j]))
        half = _ZOOM * m["t"][-1]
        window = (m["t"] >= m["t"][i] - half) & (m["t"] <= m["t"][i] + half)
        ax = axes[-1, c]
        ax.plot(m["t"][window], ratio[window, j], ".-", ms=2.5, lw=0.7, color="tab:blue")
        hit = window & over[:, j]
        ax.scatter(m["t"][hit], ratio[hit, j], s=9, color=_OVER, zorder=3)
        ax.axhline(1.0, color=_OVER, lw=0.8, ls="--")
        ax.set_title(f"zoom: {names[j]}, highest |τ|/τmax {ratio[i, j]:.3f} at t = {m['t'][i]:.3f} s",
                     fontsize=8)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.tick_params(labelsize=7)
        if c == 0:
            ax.set_ylabel("|τ|/τmax", fontsize=8)
    if not tables:
        axes[0, 0].text(0.5, 0.5, "no run measured", ha="center", transform=axes[0, 0].transAxes)
    fig.suptitle("measured |τ|/τmax per joint (limit at 1, samples over it in red)", fontsize=10)
    return fig


def _episodes(plt, summary, history):
    fig, ax = plt.subplots(figsize=(8, 4))
    few = history["episode"].size < 200                     # a few dots must be seen, many must not blot
    ax.plot(history["episode"], history["T"], "o" if few else ".", ms=5 if few else 2,
            label=f"{summary['learner']}: successful episodes ({history['episode'].size})")
    ax.step(history["episode"], np.minimum.accumulate(history["T"]), where="post", color="tab:green", lw=1,
            label="fastest so far")
    ax.axhline(history["T"].min(), color="k", lw=0.8, ls=":", label=f"fastest: T = {history['T'].min():.4f} s")
    ax.legend(fontsize=8)
    ax.set_xlabel("episode")
    integer_axis(ax.xaxis)
    plain_axis(ax.xaxis)
    plain_axis(ax.yaxis)
    ax.set_ylabel("trajectory time T [s]")
    ax.set_title("step 1: trajectory time of successful episodes")
    return fig


def _loop(plt, runs, title: str):
    """T, the highest |τ|/τmax and the samples over a limit of every run on the plant."""
    fig, (top, mid, low) = plt.subplots(3, 1, figsize=(8, 6.2), sharex=True)
    k = np.array([r["k"] for r in runs])
    clean = np.array([r["violations"] == 0 for r in runs], dtype=bool)
    T = np.array([r["T"] for r in runs])
    peak = np.array([max(r["max_torque_ratio"]) for r in runs]) if runs else np.zeros(0)
    top.plot(k, T, "-", color="0.6", lw=1)
    top.plot(k[clean], T[clean], "o", color="tab:green", label="violation-free")
    top.plot(k[~clean], T[~clean], "o", color=_OVER, label="over a limit")
    top.set_ylabel("T [s]")
    plain_axis(top.yaxis)
    if runs:
        top.legend(fontsize=8)
    mid.plot(k, peak, "-", color="0.6", lw=1)
    mid.plot(k, peak, "o", color="tab:blue")
    mid.axhline(1.0, color=_OVER, lw=0.8, ls="--")
    mid.set_ylabel("highest |τ|/τmax")
    plain_axis(mid.yaxis)
    low.bar(k, [r["violations"] for r in runs], color=_OVER, alpha=0.7)
    low.set_ylabel("samples over\na limit")
    integer_axis(low.yaxis)
    low.set_xlabel("run on the plant (0: step 1's trajectory)")
    integer_axis(low.xaxis)
    if runs:
        low.set_xlim(k[0] - 0.5, k[-1] + 0.5)
    top.set_title(title, fontsize=10)
    return fig


def _save(fig, run_dir: str, name: str) -> str:
    import matplotlib.pyplot as plt

    target = os.path.join(run_dir, name)
    tmp = target + ".tmp.png"
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, target)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):          # the figure could not take its place: leave nothing behind
            os.unlink(tmp)
    return target
