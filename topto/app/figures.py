"""Figures of a run directory (matplotlib, PNG), drawn from its files alone.

``topto plan`` draws them at the end of a run; ``topto report DIR`` draws them again.

- ``phase_plane.png``: the maximum-velocity curve and the infeasible states above it, the
  states marked in step 2, step 1's and the final trajectory, and the baselines';
- ``torques.png``: measured torque against time per joint, with the limits, for step 1,
  the final run and the NI-like / toppra baselines when run (paper Figs. 8–9);
- ``convergence.png``: trajectory time of step 1's successful episodes against the episode
  (paper Fig. 7);
- ``interactions.png``: T and samples over a limit against the run on the plant.
"""

from __future__ import annotations

import json
import os

import numpy as np

from topto.core.errors import ConfigError

__all__ = ["draw_figures", "FIGURES"]

FIGURES = ("phase_plane.png", "torques.png", "convergence.png", "interactions.png")


def _table(path: str) -> dict[str, np.ndarray] | None:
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


def draw_figures(run_dir: str) -> list[str]:
    """Draw every figure of ``run_dir`` into it; return the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary_file = os.path.join(run_dir, "summary.json")
    if not os.path.isfile(summary_file):
        raise ConfigError(f"{run_dir} is not a run directory (no summary.json)")
    with open(summary_file, encoding="utf-8") as f:
        summary = json.load(f)
    runs = summary.get("interactions") or []
    folders = [os.path.join(run_dir, "interactions", f"{r['k']:03d}") for r in runs]
    names = summary["joint_names"]
    limits = np.asarray(summary["limits"]["torque"], dtype=float)
    baselines = {name: os.path.join(run_dir, "baselines", name) for name in (summary.get("baselines") or {})
                 if os.path.isdir(os.path.join(run_dir, "baselines", name))}
    written = []

    # Phase plane ---------------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(8, 5))
    mvc = _table(os.path.join(run_dir, "mvc.csv"))
    top = None
    if mvc is not None:
        finite = np.isfinite(mvc["sd"])
        ax.plot(mvc["s"][finite], mvc["sd"][finite], color="0.3", lw=1, label="maximum-velocity curve (kinematic)")
        top = np.nanmax(mvc["sd"][finite]) if finite.any() else None
        if top is not None:
            ax.fill_between(mvc["s"], np.where(finite, mvc["sd"], 1.1 * top), 1.1 * top, color="0.9",
                            label="infeasible states (above the MVC)")
    marked = [m for m in (_table(os.path.join(f, "marked.csv")) for f in folders) if m is not None]
    ms = np.concatenate([m["s"] for m in marked]) if marked else np.zeros(0)
    if ms.size:
        ax.scatter(ms, np.concatenate([m["sd"] for m in marked]), s=8, color="tab:red", marker="x",
                   label=f"marked states ({ms.size})", zorder=3)
    for label, folder, style in ((f"step 1, T = {runs[0]['T']:.4f} s" if runs else "step 1",
                                  folders[0] if folders else None, "tab:blue"),
                                 (f"final, T = {runs[-1]['T']:.4f} s" if runs else "final",
                                  folders[-1] if len(folders) > 1 else None, "tab:green")):
        if folder is not None:
            traj = _table(os.path.join(folder, "trajectory.csv"))
            ax.plot(traj["s"], traj["sd"], color=style, lw=1.5, label=label)
    for name, folder in baselines.items():
        traj = _table(os.path.join(folder, "trajectory.csv"))
        ax.plot(traj["s"], traj["sd"], lw=1, ls="--", label=f"{name}, T = {summary['baselines'][name]['T']:.4f} s")
    ax.set_xlabel("s [-]")
    ax.set_ylabel("ṡ [1/s]")
    if top is not None:
        ax.set_ylim(0, 1.1 * top)
    ax.set_title(f"phase plane — {summary['robot']} / {summary['path']} / {summary['plant']}")
    ax.legend(fontsize=8, loc="upper right")
    written.append(_save(fig, run_dir, "phase_plane.png"))

    # Torques against limits ------------------------------------------------------------
    series = []
    if folders:
        series.append(("step 1", os.path.join(folders[0], "measurement.csv")))
    if len(folders) > 1:
        series.append(("final", os.path.join(folders[-1], "measurement.csv")))
    for name in ("ni", "toppra"):
        if name in baselines:
            series.append((name, os.path.join(baselines[name], "measurement.csv")))
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.6 * len(names)), sharex=True, squeeze=False)
    for label, file in series:
        m = _table(file)
        for j, joint in enumerate(names):
            axes[j, 0].plot(m["t"], m[f"tau_{joint}"], lw=0.8, label=label)
    for j, joint in enumerate(names):
        for sign in (-1, 1):
            axes[j, 0].axhline(sign * limits[j], color="k", lw=0.8, ls=":")
        axes[j, 0].set_ylabel(f"{joint}\n[N·m]", fontsize=8)
    axes[0, 0].legend(fontsize=7, ncol=len(series) or 1, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("measured torques and limits")
    written.append(_save(fig, run_dir, "torques.png"))

    # Convergence (Fig. 7) --------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(8, 4))
    history = _table(os.path.join(run_dir, "learning_history.csv"))
    if history is not None and history["episode"].size:
        ax.plot(history["episode"], history["T"], ".", ms=2, label=f"{summary['learner']}: successful episodes")
        ax.legend(fontsize=8)
    else:                                     # a solver (dp, greedy): no episodes to show
        ax.text(0.5, 0.5, f"{summary['learner']} learns no episodes", ha="center", transform=ax.transAxes)
    ax.set_xlabel("episode")
    ax.set_ylabel("trajectory time T [s]")
    ax.set_title("step 1: trajectory time of successful episodes")
    written.append(_save(fig, run_dir, "convergence.png"))

    # Interaction history ----------------------------------------------------------------
    fig, ax = plt.subplots(figsize=(8, 4))
    k = [r["k"] for r in runs]
    ax.plot(k, [r["T"] for r in runs], "o-", color="tab:blue", label="T [s]")
    ax.set_xlabel("run on the plant")
    ax.set_ylabel("T [s]", color="tab:blue")
    twin = ax.twinx()
    twin.bar(k, [r["violations"] for r in runs], alpha=0.3, color="tab:red", label="samples over a limit")
    twin.set_ylabel("samples over a limit", color="tab:red")
    ax.set_title("interaction history")
    written.append(_save(fig, run_dir, "interactions.png"))
    return written


def _save(fig, run_dir: str, name: str) -> str:
    import matplotlib.pyplot as plt

    target = os.path.join(run_dir, name)
    tmp = target + ".tmp.png"
    fig.tight_layout()
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, target)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):          # the figure could not take its place: leave nothing behind
            os.unlink(tmp)
    return target
