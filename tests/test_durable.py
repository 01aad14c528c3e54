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


def _run_or_resume(out: str, log: str, commits: int, offset: int, how: str) -> None:
    """The child: start the run, or resume it when it was started already, and SIGKILL itself at an event.

    Events, in the order ``plan`` meets them: a stage starts (set-up, a run, relearning), a chunk of
    learning episodes is done, a run-directory file is written (atomically), a run's folder is
    committed. The kill is at the ``offset``-th event after this child's ``commits``-th commit (from
    its start if 0): ``before`` or ``after`` the event, or (a write) ``torn``: half the file in its
    temporary, as a kill in the middle of the write leaves it. Each event is logged to ``log`` first.
    """
    import tempfile
    import traceback

    import topto.core.files as files
    import topto.runs.checkpoint as checkpoint

    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    seen = {"events": 0, "commits": 0, "from": 0 if commits == 0 else None}     # from: the commits-th commit

    def event(kind: str, what: str, act=lambda: None, torn=None):
        here = seen["from"] is not None and seen["events"] == seen["from"] + offset
        when = "before" if how == "torn" and torn is None else how        # only a write is torn
        os.write(fd, f"{seen['events']} {kind} {what}{f' KILL {when}' if here else ''}\n".encode())
        seen["events"] += 1
        if here and when == "torn":
            torn()
        if here and when != "after":
            os.kill(os.getpid(), signal.SIGKILL)
        result = act()
        if kind == "commit":
            seen["commits"] += 1
            if seen["commits"] == commits:
                seen["from"] = seen["events"]
        if here:
            os.kill(os.getpid(), signal.SIGKILL)
        return result

    write, commit = files.atomic_write_bytes, checkpoint.InteractionWriter.commit

    def atomic_write_bytes(path: str, data: bytes) -> None:
        def torn():
            folder = os.path.dirname(os.path.abspath(path))
            os.makedirs(folder, exist_ok=True)
            tmp, _ = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
            os.write(tmp, data[:len(data) // 2])

        event("write", os.path.relpath(path, out), lambda: write(path, data), torn)

    # In this child only (it never returns): every file of the run directory goes through these.
    files.atomic_write_bytes = checkpoint.atomic_write_bytes = atomic_write_bytes
    checkpoint.InteractionWriter.commit = lambda self: event("commit", os.path.basename(self.final),
                                                             lambda: commit(self))
    calls = dict(stage=lambda message: event("stage", message),
                 progress=lambda done, cap: event("learn", f"{done} episodes"))
    try:
        if os.path.exists(os.path.join(out, "plan.json")):
            plan(resume_config(out), resume=True, **calls)
        else:
            plan(PlanConfig(**CONFIG, out=out), **calls)
    except BaseException:
        traceback.print_exc()
        os._exit(1)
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


@pytest.mark.slow
def test_fifty_random_kills_lose_nothing_and_end_at_the_uninterrupted_result(tmp_path, reference):
    out = str(tmp_path / "run")
    fork = multiprocessing.get_context("fork")
    rng = random.Random(7)
    total = len(reference.interactions)
    complete, progress, finished, whole, credit = 0, [], 0, None, -0.5
    for kill in range(50):
        # Every kill is placed by an event, never by the clock. Each child lets `commits` runs commit,
        # paced so that every run is complete by kill 45 (the first two kills before run 0); then it dies
        # `offset` events on: in a run (~13 events from the summary after a commit through relearning
        # and the run's files to the next commit), in set-up or learning step 1 (~12, no step 1 yet), or
        # in a resumed child's set-up, relearning and run (~28). Once every run is complete, the kills
        # land in the last 3 of the `whole` events a finished run's child has: its summary writing.
        credit += (total - complete) / max(1, 45 - kill)
        commits = int(credit)
        credit -= commits
        fresh = not os.path.exists(os.path.join(out, STEP1_FILE))
        window = 13 if commits else 12 if fresh else 28
        offset = rng.randrange(window) if complete < total or whole is None else whole - 1 - rng.randrange(3)
        how = rng.choice(("before", "after", "torn"))
        log = str(tmp_path / f"events-{kill:02d}.log")
        child = fork.Process(target=_run_or_resume, args=(out, log, commits, offset, how))
        child.start()
        child.join()
        with open(log, encoding="utf-8") as fh:
            events = fh.read().splitlines()
        killed = bool(events) and " KILL " in events[-1]
        assert child.exitcode == (-signal.SIGKILL if killed else 0), f"the child failed after {events[-1:]}"
        before, complete = complete, _check_consistent(out, reference, complete)
        progress.append(complete - before)
        if not killed:
            finished += 1
            whole = len(events) if before == total else whole      # a finished run's events
        print(f"kill {kill:2d}: {'event ' + events[-1] if killed else f'none, finished after {len(events)} events'}"
              f" -> {complete - before} run(s) gained, {complete} complete")
    torn = sum(name.startswith(".tmp-") for _, _, names in os.walk(out) for name in names)
    print("complete runs gained per kill:", progress, f"({finished} children finished, {torn} torn temporaries)")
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


def _default_signals() -> None:
    """In the child before exec: Ctrl-C and kill as a shell gives them, whatever this test process
    inherited (a signal ignored here would be ignored by the child's Python too)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _topto(*args, **kwargs):
    return subprocess.Popen([sys.executable, "-m", "topto.app.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_default_signals, **kwargs)


#: The ``topto`` command, but once run 3 is committed it says so on stdout and waits for a line on
#: stdin: the test's signal then lands in the loop's next step, however fast or busy the machine.
_RUN_3_WAITS = """
import sys
import topto.app.plan as api
from topto.app.cli import main

plan = api.plan

def waiting(config, *, on_interaction=None, **kwargs):
    def committed(record):
        if on_interaction is not None:
            on_interaction(record)
        if record["k"] == 3:
            print("run 3 committed", flush=True)
            sys.stdin.readline()
    return plan(config, on_interaction=committed, **kwargs)

api.plan = waiting
main()
"""


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT, signal.SIGTERM])
def test_the_topto_command_killed_or_interrupted_mid_loop_resumes_to_the_same_result(tmp_path, reference, sig):
    out = str(tmp_path / "run")
    args = ["plan", "--path", "cosine", "--plant", "pinocchio", "--mismatch", "friction", "--grid", "100x120",
            "--learner", "topto-sarsa", "--marking", "paper",
            "--verify", "1", "--max-interactions", "60", "--no-figures", "--out", out]
    proc = subprocess.Popen([sys.executable, "-c", _RUN_3_WAITS, *args], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_signals)
    for line in proc.stdout:                 # the run's own lines, then the marker
        if line == "run 3 committed\n":
            break
    else:
        raise AssertionError(f"run 3 was never committed: {proc.communicate()}")
    proc.stdin.write("\n")
    proc.stdin.flush()                      # the loop goes on, and is stopped at once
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


#: The ``topto`` command, but step 1's first chunk of learning episodes (``plan``'s ``progress``) says
#: so on stdout and waits there for a signal: Ctrl-C then lands while learning, however fast the machine.
_LEARNING_WAITS = """
import signal
import topto.app.plan as api
from topto.app.cli import main

plan = api.plan

def waiting(config, *, progress=None, **kwargs):
    def learning(done, total):
        if progress is not None:
            progress(done, total)
        # SIGINT held back until this waits for it (a signal.pause() misses one that lands just
        # before it), then raised here, inside learning, as Ctrl-C at a terminal raises it.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        print("learning step 1", flush=True)
        signal.sigwait({signal.SIGINT})
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        raise KeyboardInterrupt
    return plan(config, progress=learning, **kwargs)

api.plan = waiting
main()
"""


def test_ctrl_c_while_learning_step_1_says_how_to_resume(tmp_path):
    out = str(tmp_path / "run")
    pytest.importorskip("topto_qlearning")
    # q-learning (a plugin the README installs) learns the cosine for ~4 s: SIGINT after its first chunk.
    env = {k: v for k, v in os.environ.items() if k != "TOPTO_DISABLE_PLUGIN_AUTOLOAD"}
    proc = subprocess.Popen([sys.executable, "-c", _LEARNING_WAITS, "plan", "--path", "cosine", "--plant",
                             "pinocchio", "--learner", "q-learning", "--no-figures", "--out", out],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_default_signals)
    assert proc.stdout.readline() == "learning step 1\n", proc.communicate()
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
    # The digest taken out with the edit is refused too.
    del record["config_digest"]
    with open(os.path.join(out, "plan.json"), "w", encoding="utf-8") as fh:
        json.dump(record, fh)
    with pytest.raises(ConfigError, match="has no configuration digest") as info:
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
