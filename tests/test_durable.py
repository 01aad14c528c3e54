"""Durable runs (issue 7): a run killed at any instant resumes from its last complete
interaction and ends exactly where an uninterrupted run with the same seed ends.

The kill tests are real: a process running ``plan`` is sent SIGKILL at random
moments (forked from this one, so that each cycle costs no interpreter start-up),
and once more through the ``topto`` command itself, with SIGKILL and with SIGINT.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from topto import __version__
from topto.app.plan import PlanConfig, plan, resume_config
from topto.core.errors import ConfigError
from topto.runs.checkpoint import LEARNED_FILE, RUN_FILE, STATE_FILE, STEP1_FILE, committed_folders

# cosine, friction only, 100×120: 33 runs to a violation-free, verified trajectory in ~2 s.
# topto-sarsa (the paper's) keeps the largest learner state to commit; marking as the paper does.
CONFIG = dict(path="cosine", plant="pinocchio", mismatch="friction", grid=(100, 120), verify=1,
              max_interactions=60, learner="topto-sarsa", marking="paper")
#: Wall-clock figures, different on every run by nature.
TIMINGS = {"learn_s", "plant_s", "relearn_s"}
FILES = ("record.json", RUN_FILE, LEARNED_FILE, "trajectory.csv", "measurement.csv", "marked.csv")


def _figures(records: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in records]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (it also compiles the kernels before anything is forked)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    result = plan(PlanConfig(**CONFIG, out=str(out)))
    assert result.summary["final"]["status"] == "violation-free"
    assert len(result.interactions) >= 10       # enough runs for kills to land between them
    return result


def _run_or_resume(out: str) -> None:
    """The child: start the run, or resume it when it was started already."""
    try:
        if os.path.exists(os.path.join(out, "plan.json")):
            plan(resume_config(out), resume=True)
        else:
            plan(PlanConfig(**CONFIG, out=out))
    finally:
        os._exit(0)


def _check_consistent(out: str, reference, at_least: int) -> int:
    """Every complete run is whole and equal to the uninterrupted run's; return how many there are."""
    folders = committed_folders(out)
    assert len(folders) >= at_least, "a complete run was lost"
    expected = _figures(reference.summary["interactions"])
    for k, folder in enumerate(folders):
        assert all(os.path.isfile(os.path.join(folder, f)) for f in FILES), folder
        with open(os.path.join(folder, "record.json"), encoding="utf-8") as fh:
            assert _figures([json.load(fh)]) == [expected[k]], f"run {k} differs from the uninterrupted run"
    if folders:
        assert os.path.isfile(os.path.join(folders[-1], STATE_FILE))
    if os.path.exists(os.path.join(out, "summary.json")):
        with open(os.path.join(out, "summary.json"), encoding="utf-8") as fh:
            summary = json.load(fh)             # never half written
        assert _figures(summary["interactions"]) == expected[:len(summary["interactions"])]
    return len(folders)


def test_fifty_random_kills_lose_nothing_and_end_at_the_uninterrupted_result(tmp_path, reference):
    out = str(tmp_path / "run")
    fork = multiprocessing.get_context("fork")
    rng = random.Random(7)
    complete, progress = 0, []
    earliest = 0.2          # [s] after the fork; tuned as it goes (the machine may be busy)
    for _ in range(50):
        child = fork.Process(target=_run_or_resume, args=(out,))
        child.start()
        # ~0.3 s of set-up (the kernels are compiled already), then ~55 ms a run: a kill
        # lands in set-up, learning, a run on the plant or a commit.
        time.sleep(rng.uniform(earliest, earliest + 0.12))
        os.kill(child.pid, signal.SIGKILL)
        child.join()
        before, complete = complete, _check_consistent(out, reference, complete)
        progress.append(complete - before)
        # Aim at a complete run every third kill or so, so that the 50 kills spread over the run.
        earliest = min(max(earliest + (-0.02 if complete > before else 0.01), 0.05), 2.0)
    print("complete runs gained per kill:", progress)
    total = len(reference.interactions)
    mid_run = sum(1 for gained in np.cumsum(progress) if gained < total)
    assert complete >= 5 and mid_run >= 40, f"the kills should land in the run: {progress}"
    result = plan(resume_config(out), resume=True)
    _check_consistent(out, reference, len(reference.interactions))
    assert _figures(result.summary["interactions"]) == _figures(reference.summary["interactions"])
    assert ({k: v for k, v in result.summary["final"].items() if k not in TIMINGS}
            == {k: v for k, v in reference.summary["final"].items() if k not in TIMINGS})
    last, ref = result.interactions[-1], reference.interactions[-1]
    assert np.array_equal(last.measurement.tau, ref.measurement.tau)
    assert np.array_equal(last.learned.path, ref.learned.path)
    assert len(result.summary["resumed"]) >= 1


def test_a_finished_run_resumes_to_the_same_summary_without_running_again(tmp_path, reference):
    out = str(tmp_path / "run")
    shutil.copytree(reference.run_dir, out)
    result = plan(resume_config(out), resume=True)
    assert result.summary["interactions"] == reference.summary["interactions"]   # read back, timings too
    assert result.summary["final"]["T"] == reference.summary["final"]["T"]


def test_a_run_directory_with_runs_is_not_started_over(tmp_path, reference):
    out = str(tmp_path / "run")
    shutil.copytree(reference.run_dir, out)
    with pytest.raises(ConfigError, match=r"holds \d+ complete run\(s\) of this configuration: continue them "
                                          r"with --resume"):
        plan(PlanConfig(**CONFIG, out=out))


@pytest.mark.parametrize("damage, message", [
    (lambda out: os.unlink(os.path.join(out, "interactions", "001", RUN_FILE)), "cannot read the run"),
    (lambda out: shutil.rmtree(os.path.join(out, "interactions", "001")), "has run 002 but no run 001"),
    (lambda out: open(os.path.join(out, STEP1_FILE), "wb").write(b"junk"), "is not a topto checkpoint"),
    (lambda out: open(os.path.join(out, "interactions", "001", LEARNED_FILE), "wb").write(b"PK junk"),
     "is not a topto checkpoint"),
    (lambda out: open(os.path.join(out, "step1.ckpt"), "wb").write(b"junk"),
     rf"written by topto {re.escape(__version__)}, whose checkpoints \(step1\.ckpt\) can run any code when opened"),
    (lambda out: open(os.path.join(out, "interactions", "002", RUN_FILE), "wb").write(b"PK junk"),
     "cannot read the run"),
])
def test_a_damaged_run_directory_is_refused_in_one_line(tmp_path, reference, damage, message):
    out = str(tmp_path / "run")
    shutil.copytree(reference.run_dir, out)
    damage(out)
    with pytest.raises(ConfigError, match=message) as info:
        plan(resume_config(out), resume=True)
    assert "\n" not in str(info.value)


def test_a_checkpoint_of_another_version_or_problem_is_refused(tmp_path, reference, monkeypatch):
    import topto.runs.checkpoint as checkpoint

    out = str(tmp_path / "run")
    shutil.copytree(reference.run_dir, out)
    monkeypatch.setattr(checkpoint, "__version__", "0.0.1")
    before = open(os.path.join(out, "plan.json"), "rb").read()
    with pytest.raises(ConfigError, match=rf"written by topto {re.escape(__version__)} .*this is topto 0\.0\.1"):
        plan(resume_config(out), resume=True)
    assert open(os.path.join(out, "plan.json"), "rb").read() == before     # left for that version
    monkeypatch.undo()
    with open(os.path.join(out, "plan.json"), encoding="utf-8") as fh:
        record = json.load(fh)
    record["config"]["velocity"] = [v * 0.9 for v in reference.summary["limits"]["velocity"]]
    with open(os.path.join(out, "plan.json"), "w", encoding="utf-8") as fh:
        json.dump(record, fh)
    with pytest.raises(ConfigError, match="plan.json was edited after the run started"):
        resume_config(out)
    # Edited with its digest made to match: the checkpoints' fingerprint still refuses another problem.
    from topto.app.plan_record import config_digest

    record["config_digest"] = config_digest(record["config"])
    with open(os.path.join(out, "plan.json"), "w", encoding="utf-8") as fh:
        json.dump(record, fh)
    with pytest.raises(ConfigError, match="belongs to another problem"):
        plan(resume_config(out), resume=True)


def _topto(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "topto.app.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kwargs)


def _wait_for(folder: str, proc, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not os.path.exists(folder):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, f"{folder} never appeared"
        time.sleep(0.005)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT, signal.SIGTERM])
def test_the_topto_command_killed_or_interrupted_mid_loop_resumes_to_the_same_result(tmp_path, reference, sig):
    out = str(tmp_path / "run")
    args = ["plan", "--path", "cosine", "--plant", "pinocchio", "--mismatch", "friction", "--grid", "100x120",
            "--learner", "topto-sarsa", "--marking", "paper",
            "--verify", "1", "--max-interactions", "60", "--no-figures", "--out", out]
    proc = _topto(*args)
    _wait_for(os.path.join(out, "interactions", "003"), proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    if sig != signal.SIGKILL:          # Ctrl-C, or `kill PID`: a clean stop
        assert proc.returncode == 130 and "Traceback" not in err
        assert f"topto plan --resume {out}" in err and len(err.strip().splitlines()) == 1, err
    else:
        assert proc.returncode == -signal.SIGKILL
    done = _check_consistent(out, reference, 4)
    resumed = _topto("plan", "--resume", out, "--json", "--no-figures")
    stdout, err = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, err
    summary = json.loads(stdout)
    assert _figures(summary["interactions"]) == _figures(reference.summary["interactions"])
    assert summary["final"]["T"] == reference.summary["final"]["T"]
    assert summary["resumed"][-1]["after_runs"] == done


def test_ctrl_c_while_learning_step_1_says_how_to_resume(tmp_path):
    out = str(tmp_path / "run")
    pytest.importorskip("topto_qlearning")
    # q-learning (a plugin the README installs) learns the cosine for ~4 s.
    env = {k: v for k, v in os.environ.items() if k != "TOPTO_DISABLE_PLUGIN_AUTOLOAD"}
    proc = _topto("plan", "--path", "cosine", "--plant", "pinocchio", "--learner", "q-learning",
                  "--no-figures", "--out", out, env=env)
    _wait_for(os.path.join(out, "plan.json"), proc)      # written just before learning starts
    time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip() == (f"topto: interrupted while learning step 1 (nothing ran on the plant); "
                           f"run it again with: topto plan --resume {out}")
    assert not os.path.exists(os.path.join(out, "interactions"))


def test_runs_past_999_are_read_back_in_order(tmp_path):
    for k in (0, 1, 999, 1000, 1001):
        (tmp_path / "interactions" / f"{k:03d}").mkdir(parents=True)
    with pytest.raises(ConfigError, match="has run 999 but no run 002"):
        committed_folders(str(tmp_path))
    for k in range(2, 999):
        (tmp_path / "interactions" / f"{k:03d}").mkdir()
    names = [os.path.basename(f) for f in committed_folders(str(tmp_path))]
    assert names[-3:] == ["999", "1000", "1001"] and len(names) == 1002


def test_a_run_directory_in_use_by_another_process_is_refused(tmp_path):
    from topto.runs.layout import lock as _lock

    out = str(tmp_path / "run")
    os.makedirs(out)
    held = _lock(out)
    try:
        with pytest.raises(ConfigError, match="is in use by another topto process"):
            plan(PlanConfig(**CONFIG, out=out))
    finally:
        held.close()


def test_baselines_already_run_are_not_run_again_on_resume(tmp_path):
    out = str(tmp_path / "run")
    config = PlanConfig(path="line", plant="pinocchio", grid=(60, 80), baselines=["ni"], out=out)
    first = plan(config).summary["baselines"]["ni"]
    again = plan(resume_config(out), resume=True).summary["baselines"]["ni"]
    assert again == first                      # plan_s too: read back, not planned and run again


def test_run_directory_files_follow_the_umask_not_0600(tmp_path):
    """A run directory is read by the team: its files get the umask's mode, not mkstemp's 0600."""
    from topto.core.files import _UMASK, atomic_write

    atomic_write(str(tmp_path / "a.txt"), "x")
    assert os.stat(tmp_path / "a.txt").st_mode & 0o777 == 0o666 & ~_UMASK


@pytest.mark.parametrize("key, value", [("learner", "dp"), ("seed", 7), ("update", "transition"),
                                        ("max_interactions", 1)])
def test_an_edited_plan_json_is_refused_on_resume(tmp_path, reference, key, value):
    out = str(tmp_path / "run")
    shutil.copytree(reference.run_dir, out)
    with open(os.path.join(out, "plan.json"), encoding="utf-8") as fh:
        record = json.load(fh)
    record["config"][key] = value
    with open(os.path.join(out, "plan.json"), "w", encoding="utf-8") as fh:
        json.dump(record, fh)
    with pytest.raises(ConfigError, match="plan.json was edited after the run started") as info:
        resume_config(out)
    assert "\n" not in str(info.value)


def test_a_step_1_of_another_learner_copied_in_is_refused(tmp_path, reference):
    """Same problem, same fingerprint, another learner: its result is not this run's."""
    other = str(tmp_path / "other")
    plan(PlanConfig(**{**CONFIG, "learner": "dp"}, out=other))
    out = str(tmp_path / "run")
    shutil.copytree(reference.run_dir, out)
    shutil.copy(os.path.join(other, STEP1_FILE), os.path.join(out, STEP1_FILE))
    with pytest.raises(ConfigError, match=r"was learnt by 'dp', not by this run's learner"):
        plan(resume_config(out), resume=True)
