"""``topto sweep`` (issue 9): 12 cases equal case by case in this process, on a local pool and on
a Dask LocalCluster on loopback; a failing case recorded while the others run; resume after a
kill; malformed sweep files refused before anything runs."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.plan import PlanConfig, plan
from topto.app.sweep import figures_by_case as _table
from topto.app.sweep import load_sweep, run_sweep
from topto.core.errors import ConfigError

SWEEP = """
[axes]
path = ["line", "cosine"]
learner = ["topto-sarsa-plus", "dp"]
seed = [0, 1, 2]

[fixed]
plant = "pinocchio"
grid = "60x80"
torque = [101.0, 101.0, 35.0, 8.0, 6.5, 6.5]
max_interactions = 30
update = "transition"          # the sweep machinery, on the quick marking loop
mismatch = "mild"
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory):
    file = tmp_path_factory.mktemp("sweep") / "sweep.toml"
    file.write_text(SWEEP)
    return str(file)


@pytest.fixture(scope="module")
def sequential(sweep_file, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("sequential") / "out")
    rows = run_sweep(load_sweep(sweep_file), out, workers=0)
    assert len(rows) == 12 and all(r["status"] == "violation-free" for r in rows)
    assert any(r["runs"] > 1 for r in rows)             # the loop had work to do
    return out


def test_each_case_is_an_ordinary_run_equal_to_topto_plan(sequential, sweep_file, tmp_path):
    sweep = load_sweep(sweep_file)
    case = sweep.cases[7]
    folder = os.path.join(sequential, "cases", sweep.case_id(case))
    with open(os.path.join(folder, "summary.json"), encoding="utf-8") as fh:
        summary = json.load(fh)
    direct = plan(PlanConfig(**case, out=str(tmp_path / "direct"))).summary
    assert summary["final"]["T"] == direct["final"]["T"] and summary["seed"] == case["seed"]
    assert os.path.isfile(os.path.join(folder, "plan.json"))
    row = _table(sequential)[sweep.case_id(case)]
    assert float(row["T_final"]) == direct["final"]["T"] and row["learner"] == case["learner"]


def test_a_local_pool_gives_the_same_table(sequential, sweep_file, tmp_path):
    out = str(tmp_path / "pool")
    run_sweep(load_sweep(sweep_file), out, workers=2)
    assert _table(out) == _table(sequential)


def test_a_dask_cluster_on_loopback_gives_the_same_table(sequential, sweep_file, tmp_path):
    distributed = pytest.importorskip("distributed")
    out = str(tmp_path / "dask")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        run_sweep(load_sweep(sweep_file), out, scheduler=cluster.scheduler_address)
    assert _table(out) == _table(sequential)


def test_a_failing_case_is_recorded_and_the_others_run(tmp_path):
    file = tmp_path / "s.toml"
    file.write_text('[axes]\nseed = [0, 1]\n[fixed]\nplant = "pinocchio"\ngrid = "60x80"\n'
                    '[[case]]\nplant = "pinocchio"\ngrid = "3x2"\n')
    result = CliRunner().invoke(app, ["sweep", str(file), "--out", str(tmp_path / "out"), "--workers", "0"])
    assert result.exit_code == 1, result.output          # a case failed: the sweep says so in its status
    rows = list(_table(str(tmp_path / "out")).values())
    assert [r["status"] for r in rows] == ["violation-free", "violation-free", "failed"]
    assert "no action leaves the start state" in rows[2]["error"]
    assert "failed: no trajectory: no action leaves the start state" in result.stderr


def test_a_sweep_killed_mid_way_resumes_keeping_the_finished_cases(sequential, sweep_file, tmp_path):
    out = str(tmp_path / "out")
    proc = subprocess.Popen([sys.executable, "-m", "topto.app.cli", "sweep", sweep_file, "--out", out,
                             "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    cases = os.path.join(out, "cases")
    end = time.monotonic() + 120
    while not (os.path.isdir(cases) and sum(os.path.isfile(os.path.join(cases, d, "case.json"))
                                            for d in os.listdir(cases)) >= 4):
        assert proc.poll() is None and time.monotonic() < end
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)                 # the sweep and its worker
    proc.wait()
    # The worker dies a moment after the sweep's process on a busy machine: until then it
    # holds its case's run directory (the lock would refuse the resume of that case).
    end = time.monotonic() + 30
    while time.monotonic() < end:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.01)
    kept = {d: os.path.getmtime(os.path.join(cases, d, "case.json")) for d in os.listdir(cases)
            if os.path.isfile(os.path.join(cases, d, "case.json"))}
    assert 4 <= len(kept) < 12
    run_sweep(load_sweep(sweep_file), out, workers=0)
    assert {d: os.path.getmtime(os.path.join(cases, d, "case.json")) for d in kept} == kept   # not rerun
    got, expected = _table(out), _table(sequential)
    assert got == expected, [(k, got.get(k), expected[k]) for k in expected if got.get(k) != expected[k]]


def test_sweep_report_writes_tables_and_plots(sequential):
    result = CliRunner().invoke(app, ["sweep-report", sequential])
    assert result.exit_code == 0, result.output
    report = open(os.path.join(sequential, "report.md"), encoding="utf-8").read()
    assert "| topto-sarsa-plus | transition | 6 | 6 |" in report and "| dp | transition | 6 | 6 |" in report
    for png in ("T_final_vs_runs.png", "T_final_box.png"):
        assert os.path.getsize(os.path.join(sequential, png)) > 1000


@pytest.mark.parametrize("text, message", [
    ("[axes\n", "malformed TOML"),
    ("[axis]\nseed = [1]\n", "unknown table 'axis'"),
    ("[axes]\nlearnr = ['dp']\n", "axes.learnr: not an option of topto plan"),
    ("[axes]\nseed = 3\n", "axes.seed: must be a non-empty list"),
    ("[axes]\nseed = []\n", "axes.seed: must be a non-empty list"),
    ("[axes]\nlearner = ['dp', 'topto-sars']\n", "case 2: unknown learner 'topto-sars'"),
    ("[axes]\npath = ['nowhere/p.csv']\n", "case 1 path: no such file: nowhere/p.csv"),
    ("[axes]\npath = ['empty']\n", "axes.path[0]: folder empty holds no .csv or .json waypoint file"),
    ("[axes]\ngrid = ['big']\n", "case 1 grid"),
    ("[axes]\nseed = ['one']\n", "case 1: 'seed' must be"),
    ("[axes]\nseed = [1, 1]\n", "two cases are the same"),
    ("", "no case"),
])
def test_a_malformed_sweep_file_is_refused_before_anything_runs(tmp_path, text, message):
    (tmp_path / "empty").mkdir()
    file = tmp_path / "s.toml"
    file.write_text(text)
    result = CliRunner().invoke(app, ["sweep", str(file), "--out", str(tmp_path / "out")])
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError):
        load_sweep(str(file))


def test_dask_workers_discover_plugins_and_share_the_numba_cache(tmp_path, monkeypatch):
    """A learner from a plugin (topto-greedy, installed by the README's test command) runs on
    Dask workers, which find it through the entry points and load topto's numba cache."""
    distributed = pytest.importorskip("distributed")
    pytest.importorskip("topto_greedy")
    import topto.learners.rng  # noqa: F401  (sets topto's numba cache folder)
    from topto.plugins import Registry

    monkeypatch.delenv("TOPTO_DISABLE_PLUGIN_AUTOLOAD", raising=False)     # workers inherit the environment
    file = tmp_path / "s.toml"
    file.write_text('[axes]\nlearner = ["greedy", "topto-sarsa-plus"]\n[fixed]\nplant = "pinocchio"\ngrid = "60x80"\n')
    sweep = load_sweep(str(file), registry=Registry.from_entry_points(autoload=True))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        (found,) = client.run(_worker_view).values()
        rows = run_sweep(sweep, str(tmp_path / "out"), scheduler=cluster.scheduler_address)
    assert "greedy" in found["learners"] and found["numba_cache"] == os.environ["NUMBA_CACHE_DIR"]
    assert [r["status"] for r in rows] == ["violation-free", "violation-free"]


def _worker_view() -> dict:
    import numba

    import topto.learners.rng  # noqa: F401
    from topto.plugins import get_registry

    return {"learners": get_registry().names("learner"), "numba_cache": numba.config.CACHE_DIR}


def test_ctrl_c_stops_the_sweep_not_only_its_case(tmp_path, sweep_file, monkeypatch):
    import topto.app.plan
    from topto.core.errors import Interrupted

    started = []

    def interrupted(config, **kwargs):
        started.append(config.out)
        raise Interrupted("interrupted by the user")

    monkeypatch.setattr(topto.app.plan, "plan", interrupted)
    with pytest.raises(Interrupted):
        run_sweep(load_sweep(sweep_file), str(tmp_path / "out"), workers=0)
    assert len(started) == 1


def test_an_unwritable_sweep_folder_is_one_line(tmp_path, sweep_file):
    (tmp_path / "afile").write_text("x")
    result = CliRunner().invoke(app, ["sweep", sweep_file, "--out", str(tmp_path / "afile" / "out")])
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1 and "cannot create the sweep folder" in lines[0]


def test_a_sweep_of_too_many_cases_is_refused_before_anything_runs(tmp_path):
    file = tmp_path / "big.toml"
    file.write_text("[axes]\nseed = [" + ", ".join(map(str, range(100))) + "]\n"
                    'grid = ["60x60", "60x61", "60x62", "60x63", "60x64", "60x65", "60x66", "60x67", "60x68", "60x69",'
                    ' "61x60", "61x61", "61x62", "61x63", "61x64", "61x65", "61x66", "61x67", "61x68", "61x69"]\n'
                    "torque_margin = [0.0, 0.01, 0.02, 0.03, 0.04]\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(file), "--out", str(out), "--workers", "0"])
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert result.exit_code == 2 and len(lines) == 1, result.stderr
    assert "10000 cases (100 seed × 20 grid × 5 torque_margin)" in lines[0] and "--max-cases 1000" in lines[0]
    assert "GB of run directories" in lines[0] and not out.exists()


def test_kill_9_of_the_sweep_leaves_no_worker_running(sweep_file, tmp_path):
    psutil = pytest.importorskip("psutil")
    proc = subprocess.Popen([sys.executable, "-m", "topto.app.cli", "sweep", sweep_file, "--out",
                             str(tmp_path / "out"), "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        main = psutil.Process(proc.pid)
        end = time.monotonic() + 120
        workers = []
        while len(workers) < 2:            # the event: both pool workers exist (they run cases at once)
            assert proc.poll() is None and time.monotonic() < end, "the pool never started"
            workers = [p for p in main.children(recursive=True) if "multiprocessing" in " ".join(p.cmdline())]
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)   # the sweep's process only, not its process group
        proc.wait()
        gone, alive = psutil.wait_procs(workers, timeout=10)
        assert not alive, f"workers still running 10 s after the sweep was killed: {[p.pid for p in alive]}"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


HANGS = '''"""A learner whose learn() never returns: a case that hangs (a deadlock, a driver stuck on a read)."""
import threading

from topto import hookimpl
from topto.learners.base import Learner


class Hangs(Learner):
    name = "hangs-forever"

    def learn(self, problem, *, state=None, progress=None):
        threading.Event().wait()          # nothing ever sets it


@hookimpl
def register_learners(register):
    register("hangs-forever", Hangs, summary="test: never returns")
'''


@pytest.fixture
def hanging_learner(tmp_path, monkeypatch):
    """The learner 'hangs-forever', from a throwaway installed plugin that the sweep's spawn
    workers find as the sweep's process does (entry points on sys.path, autoload on)."""
    import topto.plugins.registry

    folder = tmp_path / "plugin"
    info = folder / "topto_hangs-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: topto-hangs\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[topto]\ntopto-hangs = topto_hangs_test\n")
    (folder / "topto_hangs_test.py").write_text(HANGS)
    monkeypatch.syspath_prepend(str(folder))                   # spawn passes sys.path to the workers
    monkeypatch.delenv("TOPTO_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    monkeypatch.setattr(topto.plugins.registry, "_REGISTRY", None)    # rebuilt with it; restored after
    yield "hangs-forever"
    sys.modules.pop("topto_hangs_test", None)


def test_a_case_that_hangs_is_stopped_at_its_timeout_and_the_others_go_on(hanging_learner, tmp_path):
    psutil = pytest.importorskip("psutil")
    file = tmp_path / "s.toml"
    file.write_text(f'[axes]\nlearner = ["dp", "{hanging_learner}"]\n'
                    '[fixed]\nplant = "pinocchio"\ngrid = "60x40"\nmax_interactions = 1\n')
    out = tmp_path / "out"
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}

    def sweep(timeout: int):
        result = CliRunner().invoke(app, ["sweep", str(file), "--out", str(out), "--workers", "2",
                                          "--case-timeout", str(timeout)])
        # The sweep has returned: its workers, the killed one included, are gone and reaped (the
        # resource tracker is multiprocessing's, one per process for its lifetime).
        left = [p for p in me.children(recursive=True)
                if p.pid not in before and "resource_tracker" not in " ".join(p.cmdline())]
        assert not left, [p.cmdline() for p in left]
        assert result.exit_code == 1, result.output            # a case failed: the sweep says so
        rows = {r["learner"]: r for r in _table(str(out)).values()}
        hung = rows[hanging_learner]
        assert (hung["status"], hung["error"]) == ("failed", f"timeout after {timeout} s")
        assert f"failed: timeout after {timeout} s" in result.stderr
        return rows["dp"]

    # Only the hung case must run past the timeout: the other's time depends on the machine (a cold
    # numba cache, a loaded CPU), so the timeout doubles until it fits — each sweep resumes the last.
    timeout = 2
    while sweep(timeout)["status"] not in ("violation-free", "max-interactions"):
        assert timeout < 64, "the normal case never finished"
        timeout *= 2
    # Running it again keeps the finished case and retries the timed-out one (it hangs again).
    cases = out / "cases"
    stamps = {d.name: (d / "case.json").stat().st_mtime_ns for d in cases.iterdir()}
    assert sweep(timeout)["status"] in ("violation-free", "max-interactions")
    again = {d.name: (d / "case.json").stat().st_mtime_ns for d in cases.iterdir()}
    (kept,) = [d for d in stamps if d.startswith("dp_")]
    assert again[kept] == stamps[kept] and all(again[d] != stamps[d] for d in stamps if d != kept)


@pytest.mark.parametrize("args, message", [
    (["--case-timeout", "0"], "--case-timeout must be a number > 0 s, got 0.0"),
    (["--case-timeout", "-1"], "--case-timeout must be a number > 0 s"),
    (["--case-timeout", "nan"], "--case-timeout must be a number > 0 s, got nan"),
    (["--case-timeout", "soon"], "Invalid value for '--case-timeout'"),
    (["--case-timeout", "5", "--workers", "0"], "--case-timeout needs worker processes (--workers 1 or more)"),
    (["--case-timeout", "5", "--scheduler", "tcp://127.0.0.1:1"], "--case-timeout works on the local pool only"),
])
def test_a_bad_case_timeout_is_one_line_before_anything_runs(sweep_file, tmp_path, args, message):
    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", "sweep", sweep_file, "--out", str(tmp_path / "out"),
                           *args], capture_output=True, text=True)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and message in lines[0], proc.stderr
    assert not (tmp_path / "out").exists()


def test_results_name_the_mismatch_a_case_ran_with_when_it_is_not_an_axis(tmp_path):
    """The mismatch column was empty unless the sweep set it: a case without one runs on `default`."""
    file = tmp_path / "s.toml"
    file.write_text('[axes]\nseed = [0]\n[fixed]\nplant = "pinocchio"\nlearner = "dp"\ngrid = "60x40"\n'
                    'max_interactions = 1\n')
    run_sweep(load_sweep(str(file)), str(tmp_path / "out"), workers=0)
    with open(tmp_path / "out" / "results.csv", encoding="utf-8") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["mismatch"] == "default" and row["plant"] == "pinocchio"
