"""The paper's experiments as commands: learners compared over seeds (Fig. 7), and Section V
reproduced (both cases on the MuJoCo plant with the `mild` mismatch, with the NI-like comparison).

``topto compare`` → :func:`compare`; ``topto reproduce`` → :func:`reproduce`.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from topto.app.plan import PlanConfig, plan
from topto.app.wiring import load_path
from topto.core.checks import check_number
from topto.core.files import write_json
from topto.learners.base import learner_keywords
from topto.robots.limits import resolve_limits

__all__ = ["compare", "reproduce", "PAPER"]

#: The paper's Section V figures (Xiao et al.): per case, NI-like's computational time [s] and
#: trajectory time [s], TOPTO-SARSA's learning time of the initial trajectory [s], its initial
#: and final trajectory times [s] and interactions, and the reduction against NI-like [%].
PAPER = {
    "line": {"ni_plan_s": 1.045, "learn_s": 14.537, "T_ni": 0.8004, "T_initial": 0.7192, "T_final": 0.7806,
             "interactions": 55, "reduction_pct": 2.4},
    "cosine": {"ni_plan_s": 1.230, "learn_s": 18.322, "T_ni": 1.3648, "T_initial": 1.2930, "T_final": 1.3065,
               "interactions": 8, "reduction_pct": 4.2},
}


def compare(path: str = "line", learners=("topto-sarsa", "sarsa"), seeds: int = 3, robot: str = "topto6",
            grid=None, episodes: int | None = None, out: str | None = None, registry=None) -> dict:
    """Step 1 of ``path`` learnt by each learner over ``seeds`` seeds; figures and a table in ``out``.

    Returns ``{"rows": [...], "figure": file}``: one row per learner and seed with T, T/T_dp,
    status, episodes, first-success episode and time, learning time.
    """
    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner
    from topto.plugins import get_registry
    from topto.robots.robot import load_robot

    reg = registry or get_registry()
    check_number(seeds, "seeds", 1, 1000, integer=True)
    factories = {name: reg.get("learner", name) for name in learners}
    config = PlanConfig(robot=robot, path=path, grid=grid)
    arm = load_robot(robot, reg)
    limits = resolve_limits(arm)
    the_path = load_path(config, arm, reg)
    constraints = reg.get("constraints", "kinematic")(the_path, velocity=limits["velocity"],
                                                      acceleration=limits["acceleration"])
    problem = build_problem(constraints, *(grid or the_path.default_grid))
    from topto.learners import _kernels

    _kernels.warm_up()
    best = DPLearner().learn(problem).T
    rows, histories = [], {}
    for name, factory in factories.items():
        for seed in range(seeds):
            learner = factory(**learner_keywords(factory, seed, episodes))
            t0 = time.perf_counter()
            result = learner.learn(problem)
            wall = time.perf_counter() - t0
            rows.append({"learner": name, "seed": seed, "T": result.T, "T_over_dp": result.T / best,
                         "status": result.status, "episodes": result.episodes,
                         "first_success_episode": result.first_success_episode,
                         "first_success_s": result.first_success_s, "learn_s": wall})
            histories.setdefault(name, []).append(np.asarray(result.history, dtype=float).reshape(-1, 2))
    out = out or os.path.join("runs", f"compare-{path}")
    os.makedirs(out, exist_ok=True)
    figure = _draw_compare(out, histories, best, path)
    write_json(os.path.join(out, "compare.json"), {"path": path, "grid": list(problem.grid.shape),
                                                   "T_dp": best, "rows": rows})
    return {"rows": rows, "T_dp": best, "figure": figure, "out": out}


def _draw_compare(out: str, histories: dict, best: float, path: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    from topto.app.figures import integer_axis

    markers = "os^vDP*Xh<>"
    fig, ax = plt.subplots(figsize=(8, 4.8))
    seeds = 0
    for colour, (name, runs) in enumerate(histories.items()):
        seeds = max(seeds, len(runs))
        for k, history in enumerate(runs):
            if history.size:
                ax.plot(history[:, 0], history[:, 1], markers[k % len(markers)], ms=2.5, alpha=0.6,
                        color=f"C{colour}", label=f"{name} ({len(runs)} seeds)" if k == 0 else None)
    ax.axhline(best, color="k", lw=0.8, ls=":", label=f"grid optimum (dp), T = {best:.4f} s")
    ax.set_xlabel("episode")
    integer_axis(ax.xaxis)
    ax.set_yscale("log")
    # Log ticks at 1, 2, 5 × 10ⁿ written as plain numbers ("0.5", "2"), not "6×10⁰".
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_ylabel("trajectory time of successful episodes [s]")
    ax.set_title(f"{path}: learners over seeds (paper Fig. 7)")
    handles, _ = ax.get_legend_handles_labels()
    handles += [Line2D([], [], ls="", marker=markers[k % len(markers)], color="0.4", label=f"seed {k}")
                for k in range(seeds)]
    ax.legend(handles=handles, fontsize=7, ncol=2, loc="upper right")
    target = os.path.join(out, "compare.png")
    fig.tight_layout()
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target


def reproduce(out: str = os.path.join("runs", "reproduce"), seed: int = 0, registry=None, stage=None) -> str:
    """Both paper cases on MuJoCo with the ``mild`` mismatch (where the paper's marking converges;
    under ``default`` it does not, see docs/method.md), with NI-like, toppra and the verified
    oracle; writes ``out/report.md`` (the paper's table beside topto's) and each case's figures."""
    from topto.app.run_report import write_report

    say = stage or (lambda message: None)
    results = {}
    for case in ("line", "cosine"):
        say(f"reproducing the {case} case")
        t0 = time.perf_counter()
        folder = os.path.join(out, case)
        # Run again over an earlier reproduction: its runs are read back (the same seed gives
        # the same runs), never mixed with new ones; the baselines run again.
        # The paper's own algorithm and marking rule: this is a reproduction.
        result = plan(PlanConfig(path=case, plant="mujoco", mismatch="mild", seed=seed,
                                 learner="topto-sarsa", update="paper",
                                 baselines=["ni", "toppra", "oracle-verified"], out=folder),
                      registry=registry, stage=stage, resume=os.path.isfile(os.path.join(folder, "plan.json")))
        write_report(result.run_dir, registry=registry)
        results[case] = (result.summary, time.perf_counter() - t0)
    report = _report(results)
    target = os.path.join(out, "report.md")
    with open(target, "w", encoding="utf-8") as f:
        f.write(report)
    return target


def _report(results: dict) -> str:
    lines = ["# The paper's Section V, reproduced by topto", "",
             "Both paper cases, learnt with TOPTO-SARSA (step 1) and relearnt on measured torques "
             "(step 2) on the `mujoco` plant with the `mild` mismatch profile; NI-like, toppra and "
             "the verified oracle planned as baselines and run on the same plant. The paper's figures are "
             "from its 6-axis GSK RB03A1 arm; topto's from its bundled `topto6` arm, so times differ "
             "in scale: compare the relations (violations, interactions, reductions).", ""]
    header = ("| case | | NI-like plan time [s] | learning, initial [s] | relearning [ms] | T NI-like [s] | "
              "T initial [s] | T final [s] | runs on the plant | reduction vs NI-like [%] | NI-like over limit | "
              "final over limit | T final / T oracle-verified |")
    lines += [header, "|" + "---|" * 13]
    for case, (summary, _wall) in results.items():
        paper = PAPER[case]
        ni = summary.get("baselines", {}).get("ni", {})
        final = summary["final"]
        relearns = final.get("relearns") or 0
        relearn_ms = f"{final['relearn_s'] / relearns * 1e3:.1f}" if relearns else "–"
        reduction = (ni["T"] - final["T"]) / ni["T"] * 100 if "T" in ni else float("nan")
        ni_over = f"{ni.get('violations', '?')} samples (peak {max(ni.get('max_torque_ratio', [float('nan')])):.3f})"
        lines.append(f"| {case} | topto | {ni.get('plan_s', float('nan')):.3f} | {summary['step1']['learn_s']:.3f} | "
                     f"{relearn_ms} | {ni.get('T', float('nan')):.4f} | {summary['step1']['T']:.4f} | "
                     f"{final['T']:.4f} | {final['interactions']} | {reduction:+.1f} | {ni_over} | "
                     f"{final['violations']} samples | {final.get('T_over_oracle', float('nan')):.4f} |")
        lines.append(f"| | paper | {paper['ni_plan_s']:.3f} | {paper['learn_s']:.3f} | < 100 | {paper['T_ni']:.4f} | "
                     f"{paper['T_initial']:.4f} | {paper['T_final']:.4f} | {paper['interactions']} | "
                     f"{paper['reduction_pct']:+.1f} | some points (Figs. 8–9) | none | – |")
    lines += ["", "Runs on the plant count every run, step 1's included (the paper's row gives its "
              "\"interactions\"). Reduction: (T NI-like − T final) / T NI-like; negative when the "
              "model-based plan is faster (and over the measured limits).", ""]
    for case, (summary, wall) in results.items():
        baselines = summary.get("baselines", {})
        lines += [f"## {case}", "",
                  f"Run directory `{case}/` ({wall:.1f} s wall"
                  f"{', its runs read back from an earlier session' if summary.get('resumed') else ''}). "
                  f"Step 1: T = {summary['step1']['T']:.4f} s in "
                  f"{summary['step1']['episodes']} episodes ({summary['step1']['status']}); final: "
                  f"{summary['final']['status']}, T = {summary['final']['T']:.4f} s after "
                  f"{summary['final']['interactions']} runs.", "",
                  "| method | T [s] | plan [s] | samples over a limit | peak measured |τ|/τmax |",
                  "|---|---|---|---|---|"]
        for name, b in baselines.items():
            if "T" in b and b.get("executed"):
                lines.append(f"| {name} | {b['T']:.4f} | {b['plan_s']:.3f} | {b['violations']} | "
                             f"{max(b['max_torque_ratio']):.3f} |")
        lines.append(f"| topto final | {summary['final']['T']:.4f} | – | {summary['final']['violations']} | "
                     f"{max(summary['final']['max_torque_ratio']):.3f} |")
        lines += ["", f"![phase plane]({case}/phase_plane.png)", f"![torques]({case}/torques.png)",
                  f"![convergence]({case}/convergence.png)", f"![interactions]({case}/interactions.png)", ""]
    return "\n".join(lines) + "\n"


def load_report_inputs(out: str) -> dict:
    """The summaries a report was made from (for tests and tools)."""
    return {case: json.load(open(os.path.join(out, case, "summary.json"), encoding="utf-8"))
            for case in ("line", "cosine")}
