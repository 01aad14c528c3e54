"""A run directory's report: its figures, its 3-D motion page and ``report.html``, which puts
the summary tables and the figures on one page (plain HTML, the images beside it, no script).

``topto plan`` writes them at the end of a run and ``topto report DIR`` again (a sweep
writes none for its cases: ``topto report`` on the case to be looked at).
"""

from __future__ import annotations

import html
import os

from topto.app.figures import FIGURES, draw_figures, read_run_summary
from topto.app.motion_page import MOTION_PAGE, write_motion_page
from topto.core.errors import ToptoError, first_line
from topto.core.files import atomic_write_bytes
from topto.core.problem import boundary_velocities

__all__ = ["REPORT_PAGE", "write_report"]

#: File name of the report page in a run directory.
REPORT_PAGE = "report.html"

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.92em; }
th, td { border-bottom: 1px solid #ddd; padding: 0.25em 0.8em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
td.over { color: #c00; font-weight: 600; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.4em 0 1.2em; }
iframe { width: 100%; height: 720px; border: 1px solid #eee; }
"""


def write_report(run_dir: str, *, motion: bool = True, registry=None, warn=None) -> list[str]:
    """Draw the figures, write the motion page (``motion``) and ``report.html``; return the files.

    A motion page that cannot be drawn (the run directory's robot cannot be rebuilt, say) does
    not keep the rest from being written: ``report.html`` says why, and so does ``warn`` (a
    callable taking one line), if given.
    """
    summary = read_run_summary(run_dir)
    files = draw_figures(run_dir, summary)
    page, missing = None, None
    if motion:
        try:
            page = write_motion_page(run_dir, summary, registry)
        except (ToptoError, ValueError, KeyError, TypeError, IndexError, ArithmeticError, RuntimeError) as exc:
            missing = f"the 3-D motion page could not be drawn: {first_line(exc)}"
            if warn is not None:
                warn(missing)
        if page is not None:
            files.append(page)
    target = os.path.join(run_dir, REPORT_PAGE)
    atomic_write_bytes(target, _page(summary, page is not None, missing).encode("utf-8"))
    return [*files, target]


def _cell(value, spec: str = "", over: bool = False) -> str:
    text = html.escape(value if isinstance(value, str) else format(value, spec))
    return f'<td class="over">{text}</td>' if over else f"<td>{text}</td>"


def boundary_text(summary: dict) -> str | None:
    """``"0.5, 0.4 1/s"``: the run's boundary velocities ṡ(0), ṡ(1) if it had any (None: from rest to rest)."""
    try:
        start, end = boundary_velocities(summary.get("boundary_velocity"))
    except ValueError:                 # none recorded (an older run) or a damaged summary: not shown
        return None
    return f"{start:g}, {end:g} 1/s" if start > 0.0 or end > 0.0 else None


def _table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    return f"<table><tr>{head}</tr>" + "".join(f"<tr>{''.join(r)}</tr>" for r in rows) + "</table>"


def _page(summary: dict, has_motion: bool, missing: str | None = None) -> str:
    s1 = summary["step1"]
    final = summary.get("final") or {}
    runs = summary.get("interactions") or []
    title = f"{summary['robot']} / {summary['path']} / {summary['learner']} / {summary['plant']}"
    facts = [("robot", summary["robot"]), ("path", summary["path"]), ("plant", summary["plant"]),
             ("mismatch profile", (summary.get("mismatch") or {}).get("name") or "–"),
             ("learner", summary["learner"]), ("grid", "x".join(map(str, summary["grid"]))),
             ("seed", str(summary.get("seed"))), ("created", str(summary.get("created", "–")))]
    boundary = boundary_text(summary)
    if boundary:
        facts.insert(6, ("boundary ṡ(0), ṡ(1)", boundary))
        # A grid path runs from rest to rest: step 1 was the continuous solve (topto.method).
        facts[4] = ("learner", f"{summary['learner']} (not run: step 1 solved between the boundary velocities)")
    lines = [f"<h1>topto run — {html.escape(title)}</h1>",
             _table(["", ""], [[_cell(k), _cell(v)] for k, v in facts])]
    outcome = [["step 1: trajectory time T", f"{s1['T']:.4f} s"],
               ["step 1: learning time", f"{s1['learn_s']:.3f} s"]]
    if runs:
        outcome.append(["step 1: samples over a limit", str(runs[0]["violations"])])
    if "T" in final:
        outcome += [["final: status", final["status"]],
                    ["final: trajectory time T", f"{final['T']:.4f} s ({(final['T_over_step1'] - 1) * 100:+.2f}% "
                                                 "on step 1)"],
                    ["runs on the plant", str(final["interactions"])],
                    ["final: samples over a limit", str(final["violations"])]]
        if "T_over_oracle" in final:
            outcome.append(["final: T / T_oracle", f"{final['T_over_oracle']:.4f}"])
    elif final.get("status"):
        outcome.append(["status", f"{final['status']}: {final.get('error') or ''}"])
    lines += ["<h2>Outcome</h2>", _table(["", ""], [[_cell(a), _cell(b)] for a, b in outcome])]
    if runs:
        lines += ["<h2>Runs on the plant</h2>",
                  _table(["run", "T [s]", "samples over a limit", "highest |τ|/τmax", "states marked"],
                         [[_cell(str(r["k"])), _cell(r["T"], ".4f"), _cell(str(r["violations"]),
                                                                           over=r["violations"] > 0),
                           _cell(max(r["max_torque_ratio"]), ".3f", over=max(r["max_torque_ratio"]) > 1),
                           _cell(str(r.get("marked", 0)))] for r in runs])]
        first, last = runs[0]["max_torque_ratio"], runs[-1]["max_torque_ratio"]
        rows = [[_cell(name), _cell(s1["peak_velocity_ratio"][j], ".3f"),
                 _cell(s1["peak_acceleration_ratio"][j], ".3f"), _cell(first[j], ".3f", over=first[j] > 1),
                 _cell(last[j], ".3f", over=last[j] > 1)] for j, name in enumerate(summary["joint_names"])]
        lines += ["<h2>Peaks per joint (fraction of the limit)</h2>",
                  _table(["joint", "|q̇|/v step 1", "|q̈|/a step 1", "|τ|/τmax step 1",
                          f"|τ|/τmax run {runs[-1]['k']}"], rows)]
    baselines = {n: b for n, b in (summary.get("baselines") or {}).items() if "T" in b and b.get("executed")}
    if baselines:
        lines += ["<h2>Model-based baselines, run on the plant</h2>",
                  _table(["method", "T [s]", "samples over a limit", "highest |τ|/τmax"],
                         [[_cell(n), _cell(b["T"], ".4f"), _cell(str(b["violations"]), over=b["violations"] > 0),
                           _cell(max(b["max_torque_ratio"]), ".3f", over=max(b["max_torque_ratio"]) > 1)]
                          for n, b in baselines.items()])]
    lines.append("<h2>Figures</h2>")
    lines += [f'<img src="{name}" alt="{name}">' for name in FIGURES]
    if has_motion:
        lines += ["<h2>The motion in 3-D</h2>",
                  f'<p><a href="{MOTION_PAGE}">Open it on its own page</a>. The arm coloured by |τ|/τmax of the '
                  "joint moving each part, measured on the last run.</p>",
                  f'<iframe src="{MOTION_PAGE}" loading="lazy" title="motion"></iframe>']
    elif missing:
        lines += ["<h2>The motion in 3-D</h2>", f"<p>{html.escape(missing)}.</p>"]
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{_STYLE}</style></head><body>{''.join(lines)}</body></html>\n")
