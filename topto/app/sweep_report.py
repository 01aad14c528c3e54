"""``topto sweep-report DIR``: tables and plots across a sweep's cases (markdown and PNG)."""

from __future__ import annotations

import os
import statistics
from collections import defaultdict

from topto.app.figures import integer_axis, plain_axis
from topto.app.sweep import FINISHED, read_results
from topto.core.errors import ConfigError

__all__ = ["sweep_report"]


def _group_key(row: dict) -> tuple[str, str]:
    # "marking": the column's name in results.csv of topto 0.1.0.
    return (str(row.get("learner") or "default"), str(row.get("update") or row.get("marking") or "default"))


def _median(values):
    values = [v for v in values if isinstance(v, float)]
    return statistics.median(values) if values else None


def _fmt(value, spec: str) -> str:
    return "–" if value is None else format(value, spec)


def sweep_report(out: str) -> list[str]:
    """Write ``report.md``, ``T_final_vs_runs.png`` and ``T_final_box.png`` into ``out``; return them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_results(out)
    if not rows:
        raise ConfigError(f"{out}: results.csv has no case yet")
    missing = sorted({"case", "status", "runs", "T_final", "T_over_step1", "T_over_oracle", "learn_s"} - set(rows[0]))
    if missing:
        raise ConfigError(f"{out}: results.csv is not a topto sweep table (no column {', '.join(missing)})")
    groups = defaultdict(list)
    for row in rows:
        groups[_group_key(row)].append(row)
    lines = [f"# Sweep `{os.path.basename(os.path.abspath(out))}`", "",
             f"{len(rows)} cases: {sum(r['status'] in FINISHED for r in rows)} "
             f"finished, {sum(r['status'] == 'violation-free' for r in rows)} violation-free, "
             f"{sum(r['status'] not in FINISHED for r in rows)} failed.", "",
             "Medians over the cases of each learner and update (every path, seed and profile):", "",
             "| learner | update | cases | violation-free | T final / T step 1 | runs | T / T_oracle "
             "| learn step 1 [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for (learner, marking), members in sorted(groups.items()):
        lines.append(f"| {learner} | {marking} | {len(members)} | "
                     f"{sum(r['status'] == 'violation-free' for r in members)} | "
                     f"{_fmt(_median([r['T_over_step1'] for r in members]), '.4f')} | "
                     f"{_fmt(_median([r['runs'] for r in members]), '.0f')} | "
                     f"{_fmt(_median([r['T_over_oracle'] for r in members]), '.4f')} | "
                     f"{_fmt(_median([r['learn_s'] for r in members]), '.3g')} |")
    failed = [r for r in rows if r["status"] not in FINISHED]
    if failed:
        lines += ["", "## Failed cases", "", "| case | error |", "|---|---|"]
        lines += [f"| {r['case']} | {str(r.get('error') or r['status']).replace('|', '/')} |" for r in failed]
    files = []
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for (learner, marking), members in sorted(groups.items()):
        pts = [(r["runs"], r["T_final"]) for r in members if r["runs"] is not None and r["T_final"] is not None]
        if pts:
            ax.scatter(*zip(*pts, strict=False), label=f"{learner} / {marking}", s=18)
    ax.set_xlabel("runs on the plant")
    integer_axis(ax.xaxis)
    ax.set_ylabel("final T [s]")
    plain_axis(ax.yaxis)
    ax.set_title("Final trajectory time against runs on the plant")
    ax.legend(fontsize=7)
    fig.tight_layout()
    files.append(os.path.join(out, "T_final_vs_runs.png"))
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    # Box plot over seeds: T_final / T_step1 of each learner and update.
    labels, data = [], []
    for (learner, marking), members in sorted(groups.items()):
        values = [r["T_over_step1"] for r in members if isinstance(r["T_over_step1"], float)]
        if values:
            labels.append(f"{learner}\n{marking}")
            data.append(values)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(data) + 1.5), 4.2))
    if data:
        ax.boxplot(data)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax.set_ylabel("final T / step-1 T")
    plain_axis(ax.yaxis)
    ax.set_title("Spread over seeds, paths and profiles")
    fig.tight_layout()
    files.append(os.path.join(out, "T_final_box.png"))
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    lines += ["", "![final T against runs](T_final_vs_runs.png)", "", "![spread](T_final_box.png)", ""]
    report = os.path.join(out, "report.md")
    with open(report, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines))
    return [report, *files]
