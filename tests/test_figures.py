"""Figures: drawn by `topto plan`, again by `topto report`, from the run directory alone."""

from __future__ import annotations

import json
import os

import pytest
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.figures import FIGURES

runner = CliRunner()


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures") / "run"
    result = runner.invoke(app, ["plan", "--plant", "mujoco", "--path", "line", "--learner", "topto-sarsa",
                                 "--baseline", "ni,toppra", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def _png(path):
    with open(path, "rb") as f:
        return f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_plan_draws_every_figure(run_dir):
    for name in FIGURES:
        assert _png(run_dir / name) and os.path.getsize(run_dir / name) > 10_000, name


def test_figures_have_what_they_show(run_dir):
    """Content, not pixels: the files they are drawn from hold the series named in the docs."""
    summary = json.loads((run_dir / "summary.json").read_text())
    history = (run_dir / "learning_history.csv").read_text().splitlines()
    assert history[0] == "episode,T" and len(history) - 1 == min(summary["step1"]["successes"], 10 ** 6)
    mvc = (run_dir / "mvc.csv").read_text().splitlines()
    assert mvc[0] == "s,sd" and len(mvc) - 1 == summary["grid"][0]
    for name in ("ni", "toppra"):
        header = (run_dir / "baselines" / name / "measurement.csv").read_text().splitlines()[0].split(",")
        assert header[0] == "t" and "tau_joint2" in header


def test_report_redraws_from_the_directory(run_dir):
    for name in FIGURES:
        os.remove(run_dir / name)
    result = runner.invoke(app, ["report", str(run_dir)])
    assert result.exit_code == 0, result.output
    assert all(_png(run_dir / name) for name in FIGURES)
    assert result.stdout.count(".png") == len(FIGURES)


def test_report_of_a_folder_that_is_no_run_is_a_one_line_error(tmp_path):
    result = runner.invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "is not a run directory (no summary.json)" in result.stderr


def test_report_writes_the_motion_page_and_report_html(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    text = (run_dir / "report.html").read_text(encoding="utf-8")
    assert f"{summary['final']['T']:.4f} s" in text and 'src="motion.html"' in text
    assert all(f'src="{name}"' in text for name in FIGURES)
    motion = (run_dir / "motion.html").read_text(encoding="utf-8")
    assert f"run {summary['interactions'][-1]['k']} (final)" in motion
    meta = _motion_meta(run_dir)
    assert meta["parts"] == 12 and meta["joints"] == summary["joint_names"]
    samples = summary["interactions"][-1]["samples"]              # 1 ms samples, a frame every 10 ms
    assert meta["frames"] == len(range(0, samples, 10)) + ((samples - 1) % 10 != 0)


def _motion_meta(run_dir) -> dict:
    """What the motion page says it holds (its ``topto-motion`` meta tag)."""
    import html
    import re

    text = (run_dir / "motion.html").read_text(encoding="utf-8")
    return json.loads(html.unescape(re.search(r'<meta name="topto-motion" content="([^"]*)">', text).group(1)))


def _figure_parts(run_dir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from topto.app import figures

    summary = json.loads((run_dir / "summary.json").read_text())
    runs = summary["interactions"]
    folders = [os.path.join(run_dir, "interactions", f"{r['k']:03d}") for r in runs]
    return plt, figures, summary, runs, folders


def test_run_axes_are_whole_numbers_and_T_has_no_offset(run_dir):
    plt, figures, summary, runs, _ = _figure_parts(run_dir)
    # Close times: the default formatter would write them as an offset "+9.93e-1" and 0.0001 steps.
    close = [dict(r, T=0.9930 + 1e-5 * n) for n, r in enumerate(runs)]
    fig = figures._loop(plt, close, "test")
    fig.canvas.draw()
    top, mid, low = fig.axes
    ticks = [t for t in low.get_xticks() if low.get_xlim()[0] <= t <= low.get_xlim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks)
    assert all(ax.yaxis.get_offset_text().get_text() == "" for ax in (top, mid))
    plt.close(fig)


def test_torques_mark_every_sample_over_a_limit(run_dir):
    plt, figures, summary, runs, folders = _figure_parts(run_dir)
    fig = figures._torques(plt, summary, runs, folders, {})
    limits = summary["limits"]["torque"]
    step1 = figures.read_table(os.path.join(folders[0], "measurement.csv"))
    over = sum(int((abs(step1[f"tau_{j}"]) > lim).sum()) for j, lim in zip(summary["joint_names"], limits, strict=True))
    assert over > 0, "the line's step 1 is over a limit under the default mismatch"
    joints = len(summary["joint_names"])
    columns = len(fig.axes) // (joints + 1)                     # step 1 and the final run
    assert columns == 2
    marked = sum(len(c.get_offsets()) for ax in fig.axes[:joints * columns:columns] for c in ax.collections)
    assert marked == over
    assert fig.axes[-2].get_title().startswith("zoom: ")        # the last row zooms on the worst joint
    plt.close(fig)


def test_convergence_shows_episodes_or_else_the_loop(run_dir):
    """An episodic learner's step 1 is a cloud of episodes; a one-pass learner (dp, topto-sarsa-plus)
    has one row of history, which as an episode plot is a single dot: the loop is shown instead."""
    plt, figures, summary, runs, _ = _figure_parts(run_dir)
    history = figures.read_table(os.path.join(run_dir, "learning_history.csv"))
    episodic = figures._convergence(plt, summary, history, runs)
    assert len(episodic.axes) == 1 and episodic.axes[0].get_xlabel() == "episode"
    one_row = {name: column[-1:] for name, column in history.items()}
    for seen in (one_row, None):                         # topto-sarsa-plus's one row; dp writes none
        loop = figures._convergence(plt, dict(summary, learner="one-pass"), seen, runs)
        assert len(loop.axes) == 3 and "one-pass records one result" in loop.axes[0].get_title()
        assert len(loop.axes[0].lines[0].get_xdata()) == len(runs)
        plt.close(loop)
    plt.close(episodic)


def test_a_mesh_robot_gets_its_chain_and_a_lost_urdf_only_a_note(tmp_path):
    """panda's links are meshes: the motion page draws its kinematic chain. A run directory
    whose robot.urdf is gone still gets its figures and report.html, which says why there is
    no motion page; the answer is a warning, not a failure."""
    out = tmp_path / "run"
    waypoints = tmp_path / "panda.csv"
    names = ",".join(f"panda_joint{j}" for j in range(1, 8))
    waypoints.write_text(f"{names}\n0,-0.3,0,-2.0,0,1.6,0.8\n0.5,0.1,0.3,-1.6,0.2,1.9,0.4\n")
    result = runner.invoke(app, ["plan", "--robot", "panda", "--path", str(waypoints), "--plant", "pinocchio",
                                 "--learner", "dp", "--grid", "60x40", "--max-interactions", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert _motion_meta(out) == {"frames": _motion_meta(out)["frames"], "parts": 0,
                                 "joints": [f"panda_joint{j}" for j in range(1, 8)]}
    os.remove(out / "robot.urdf")
    os.remove(out / "motion.html")
    result = runner.invoke(app, ["report", str(out)])
    assert result.exit_code == 0, result.output
    assert "topto: warning: the 3-D motion page could not be drawn" in result.stderr
    assert "could not be drawn" in (out / "report.html").read_text(encoding="utf-8")
    assert not (out / "motion.html").exists() and all(_png(out / name) for name in FIGURES)
