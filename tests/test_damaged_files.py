"""Damaged files are answered in one line, never a traceback: deeply nested JSON and TOML in
every file topto reads, run-directory files edited out of shape on --resume (bookkeeping out
of shape is dropped), and a run directory whose figures cannot be written."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.plan_record import config_digest

DEEP = 100_000


def _one_line(result, *fragments):
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("topto: error: "), result.stderr
    assert "Traceback" not in result.output and "RecursionError:" not in lines[0].split("(")[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def _topto(*args):
    return CliRunner().invoke(app, list(args))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    result = _topto("plan", "--learner", "dp", "--path", "cosine", "--grid", "60x60", "--max-interactions", "3",
                    "--no-figures", "--out", str(out))
    assert result.exit_code == 0, result.output
    assert (out / "interactions" / "001").is_dir()         # a relearn: the resume has runs to read
    return out


def test_a_deep_waypoint_file(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * DEEP)
    _one_line(_topto("plan", "--path", str(path), "--out", str(tmp_path / "o")), "deep.json", "nested too deeply")


def test_a_refused_plan_leaves_no_folder_behind(tmp_path, monkeypatch):
    """Without --out, the refused plan takes back the ``runs/plan-<time>/`` it made and the
    ``runs/`` it made for it; a ``runs/`` the user had stays."""
    path = tmp_path / "deep.json"
    path.write_text("[" * DEEP)
    monkeypatch.chdir(tmp_path)
    _one_line(_topto("plan", "--path", "deep.json"), "deep.json", "nested too deeply")
    assert sorted(os.listdir(tmp_path)) == ["deep.json"]
    (tmp_path / "runs").mkdir()
    _one_line(_topto("plan", "--path", "deep.json"), "deep.json", "nested too deeply")
    assert os.listdir(tmp_path / "runs") == []


@pytest.mark.parametrize("name, option", [("plan.toml", "--config"), ("profile.toml", "--mismatch")])
def test_a_deep_toml_file(tmp_path, name, option):
    path = tmp_path / name
    path.write_text("a = " + "[" * DEEP)
    _one_line(_topto("plan", option, str(path), "--out", str(tmp_path / "o")), name, "nested too deeply")


def test_a_deep_sweep_file(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text("[axes]\nseed = " + "[" * DEEP)
    _one_line(_topto("sweep", str(path), "--out", str(tmp_path / "o")), "cell.toml", "nested too deeply")


@pytest.mark.parametrize("name, command", [("plan.json", "plan"), ("summary.json", "report"),
                                           ("interactions/000/record.json", "plan")])
def test_a_deep_file_in_a_run_directory(tmp_path, run_dir, name, command):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    (copy / name).write_text("[" * DEEP)
    args = ("plan", "--resume", str(copy)) if command == "plan" else ("report", str(copy))
    _one_line(_topto(*args))
    assert json.loads((run_dir / "summary.json").read_text())["final"]["status"]      # the original is untouched


def test_report_where_a_figure_name_is_taken_by_a_folder_is_one_line(tmp_path, run_dir):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    (copy / "phase_plane.png").mkdir()
    _one_line(_topto("report", str(copy)), "cannot write the figures", "Is a directory")
    assert not [p for p in copy.iterdir() if ".tmp." in p.name]        # no half-written figure left


def _edit_npz(folder, **changes):
    file = folder / "interactions" / "000" / "run.npz"
    with np.load(file, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(file, **{**arrays, **changes})


def _plan_grid(folder, grid):
    record = json.loads((folder / "plan.json").read_text())
    record["config"]["grid"] = grid
    record["config_digest"] = config_digest(record["config"])      # edited consistently
    (folder / "plan.json").write_text(json.dumps(record))


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: _edit_npz(d, marked=np.zeros((1, 2))), "marked states are float64 numbers, not grid indices"),
    (lambda d: _edit_npz(d, info=np.array("[1, 2]")), "must be JSON objects"),
    (lambda d: _plan_grid(d, [1, 1]), "grid 1x1 is too small"),
])
def test_an_edited_file_is_one_line(tmp_path, run_dir, edit, fragment):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    edit(copy)
    _one_line(_topto("plan", "--resume", str(copy), "--no-figures"), fragment)


@pytest.mark.parametrize("key, value", [("resumed", 5), ("created", [1]), ("baselines", "x")])
def test_summary_bookkeeping_edited_out_of_shape_is_dropped(tmp_path, run_dir, key, value):
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    summary = json.loads((copy / "summary.json").read_text())
    summary[key] = value
    (copy / "summary.json").write_text(json.dumps(summary))
    result = _topto("plan", "--resume", str(copy), "--no-figures", "--json")
    assert result.exit_code == 0, result.output
    after = json.loads(result.stdout)
    assert after["final"] == {**summary["final"], **{k: after["final"][k] for k in after["final"] if k.endswith("_s")}}
    assert isinstance(after["resumed"], list) and isinstance(after["created"], str)
