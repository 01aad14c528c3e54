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
