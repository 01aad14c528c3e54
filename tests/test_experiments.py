"""`topto compare` (Fig. 7 over seeds) and `topto reproduce` (Section V) produce what they promise."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.experiments import PAPER

runner = CliRunner()


def test_compare_learners_over_seeds(tmp_path):
    result = runner.invoke(app, ["compare", "--path", "line", "--learners", "topto-sarsa,sarsa,dp", "--seeds", "2",
                                 "--grid", "120x150", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "compare.json").read_text())
    rows = {(r["learner"], r["seed"]): r for r in data["rows"]}
    assert len(rows) == 6 and data["grid"] == [120, 150]
    assert rows["dp", 0]["T_over_dp"] == 1.0
    assert all(r["T_over_dp"] >= 1.0 - 1e-12 for r in rows.values())
    # TOPTO-SARSA lands near the optimum; classical SARSA's weak convergence does not (DESIGN.md §1).
    assert max(rows["topto-sarsa", s]["T_over_dp"] for s in (0, 1)) < 1.1
    assert min(rows["sarsa", s]["T_over_dp"] for s in (0, 1)) > 1.5
    assert (tmp_path / "compare.png").stat().st_size > 10_000


@pytest.mark.slow
def test_reproduce_writes_the_report_beside_the_papers_numbers(tmp_path):
    result = runner.invoke(app, ["reproduce", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    report = (tmp_path / "report.md").read_text()
    for case, paper in PAPER.items():
        summary = json.loads((tmp_path / case / "summary.json").read_text())
        ni = summary["baselines"]["ni"]
        row = next(line for line in report.splitlines() if line.startswith(f"| {case} | topto |"))
        assert f"{summary['final']['T']:.4f}" in row and f"{ni['T']:.4f}" in row
        assert f"{paper['T_final']:.4f}" in report and f"{paper['learn_s']:.3f}" in report
        # The bar: NI-like exceeds the measured limits, topto's final trajectory does not.
        assert ni["violations"] > 0 and summary["final"]["violations"] == 0
        # Against the verified continuous oracle: the paper's topto-sarsa ends 2.5% above the grid
        # optimum on the cosine, and the grid's 500 ṡ rows cost 2% more.
        assert summary["final"]["T_over_oracle"] <= 1.05
        for figure in ("phase_plane", "torques", "convergence", "interactions"):
            assert (tmp_path / case / f"{figure}.png").is_file() and f"({case}/{figure}.png)" in report
