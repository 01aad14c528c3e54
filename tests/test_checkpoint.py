"""Checkpoints in safe formats only: a run directory from anyone can be opened without running code.

- every learner's state goes through its codec (``Learner.encode_state``/``decode_state``)
  into an ``.npz`` of plain arrays and back, bit for bit, and relearning from the state
  read back gives what relearning from the state in memory gives;
- a state read from a file is checked before a kernel indexes with it;
- a crafted run directory whose checkpoints hold a pickle payload, under the names of
  topto 0.1.0 (``.ckpt``) and under today's (an object array in an ``.npz``), is refused
  by ``topto plan --resume`` and ``topto report`` in one line, and the payload never runs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import pickle
import shutil
import zipfile

import numpy as np
import pytest
from typer.testing import CliRunner

from topto.app.cli import app
from topto.app.plan import PlanConfig, plan
from topto.core.errors import ConfigError
from topto.learners.base import Learner
from topto.learners.dp import DPLearner
from topto.learners.sarsa import SarsaLearner
from topto.learners.topto_sarsa import ToptoSarsaLearner
from topto.learners.topto_sarsa_plus import ToptoSarsaPlusLearner
from topto.runs.checkpoint import (
    LEARNED_FILE,
    LEGACY_FILES,
    STATE_FILE,
    STEP1_FILE,
    check_run_dir,
    load_learned,
    save_learned,
    save_state,
)
from topto_greedy.learner import GreedyLearner
from topto_qlearning.learner import QLearner

runner = CliRunner()
DIGEST = "0" * 64

LEARNERS = {
    "dp": lambda: DPLearner(),
    "sarsa": lambda: SarsaLearner(seed=3, max_episodes=20_000),
    "topto-sarsa": lambda: ToptoSarsaLearner(seed=3, max_episodes=20_000),
    "topto-sarsa-plus": lambda: ToptoSarsaPlusLearner(),
    "q-learning": lambda: QLearner(seed=3, epsilon=0.1),
    "greedy": lambda: GreedyLearner(),
}


def _same(a, b) -> bool:
    """Equal values, arrays bit for bit and of the same dtype and shape."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    return type(a) is type(b) and a == b


def _marks(problem, path) -> np.ndarray:
    """Two states of ``path`` in the middle, as a run over the limits would mark them."""
    marked = np.zeros(problem.grid.shape, bool)
    n = problem.grid.n
    for i in (n // 3, n // 2):
        marked[i, path[i]] = True
    return marked


@pytest.mark.parametrize("name", list(LEARNERS))
def test_every_learner_state_round_trips_bit_for_bit_and_relearns_the_same(tmp_path, small_problem, name):
    learner = LEARNERS[name]()
    learned = learner.learn(small_problem)
    step1, state_file = str(tmp_path / STEP1_FILE), str(tmp_path / STATE_FILE)
    save_learned(step1, learned, DIGEST, learner)
    save_state(state_file, learned, DIGEST, learner)
    save_learned(str(tmp_path / LEARNED_FILE), learned, DIGEST, keep_state=False)
    back = load_learned(step1, DIGEST, learner)
    for f in dataclasses.fields(learned):
        assert _same(getattr(back, f.name), getattr(learned, f.name)), f.name
    apart = load_learned(str(tmp_path / LEARNED_FILE), DIGEST, learner, state_file)
    assert _same(apart.state, learned.state)
    assert load_learned(str(tmp_path / LEARNED_FILE), DIGEST, learner).state is None
    # Relearning after marking continues from the state read back exactly as from the one in memory.
    marked = small_problem.with_marked(_marks(small_problem, learned.path))
    again = learner.learn(marked, state=learned.state)
    resumed = LEARNERS[name]().learn(marked, state=back.state)
    assert np.array_equal(resumed.path, again.path) and resumed.T == again.T
    assert resumed.episodes == again.episodes and np.array_equal(resumed.history, again.history)
    assert _same(resumed.state, again.state)


def _tamper(tmp_path, learner, learned, change) -> str:
    """``learned``'s state written, one of its arrays changed in the file by ``change``."""
    file = str(tmp_path / STATE_FILE)
    save_state(file, learned, DIGEST, learner)
    with np.load(file, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    with zipfile.ZipFile(file, "w") as zf:
        for k, v in arrays.items():
            with zf.open(k + ".npy", "w") as fh:
                np.lib.format.write_array(fh, v, allow_pickle=False)
    return file


def _set(key, value):
    def change(arrays):
        arrays[key] = value(arrays[key])
    return change


def _header(arrays):
    blk = arrays["state.blk"].copy()
    blk[arrays["state.offsets"][3, 5] + 2] = 1e6           # B_TOP far outside the block
    arrays["state.blk"] = blk


@pytest.mark.parametrize("name, change, message", [
    ("topto-sarsa", _header, "outside the grid's action ranges"),
    ("topto-sarsa", _set("state.offsets", lambda a: a + 1), "layout"),
    ("topto-sarsa", _set("state.rng", lambda a: a.astype(np.int64)), "'rng' is a int64 array"),
    ("topto-sarsa-plus", _set("state.dead", lambda a: a[:-1]), "'dead'"),
    ("q-learning", _set("state.arg", lambda a: np.full_like(a, 10 ** 6)), "greedy action"),
    ("q-learning", _set("state.q", lambda a: a[:-1]), "layout"),
])
def test_a_tampered_state_is_refused_before_a_kernel_uses_it(tmp_path, small_problem, name, change, message):
    learner = LEARNERS[name]()
    learned = learner.learn(small_problem)
    save_learned(str(tmp_path / LEARNED_FILE), learned, DIGEST, keep_state=False)
    state_file = _tamper(tmp_path, learner, learned, change)
    with pytest.raises(ConfigError, match=message) as info:
        load_learned(str(tmp_path / LEARNED_FILE), DIGEST, learner, state_file)
    assert "\n" not in str(info.value)


class _Opaque:
    """A state no codec knows."""


class _OpaqueLearner(DPLearner):
    name = "opaque"

    def learn(self, problem, *, state=None, progress=None):
        return dataclasses.replace(super().learn(problem), learner=self.name, state=_Opaque())


def test_a_state_that_cannot_be_encoded_is_recorded_and_its_resume_refused_in_one_line(tmp_path, small_problem):
    learner = _OpaqueLearner()
    learned = learner.learn(small_problem)
    save_learned(str(tmp_path / STEP1_FILE), learned, DIGEST, learner)       # the run goes on
    save_state(str(tmp_path / STATE_FILE), learned, DIGEST, learner)
    for args in ((str(tmp_path / STEP1_FILE),), (str(tmp_path / STEP1_FILE), str(tmp_path / STATE_FILE))):
        with pytest.raises(ConfigError, match="state of learner 'opaque' could not be saved .* cannot be "
                                              "resumed") as info:
            load_learned(args[0], DIGEST, learner, *args[1:])
        assert "\n" not in str(info.value)


def test_the_default_codec(small_problem):
    learner = Learner.__new__(DPLearner)
    assert learner.encode_state(None) == {} and learner.decode_state({}) is None
    state = {"a": np.arange(3, dtype=np.uint16), "b": 1.5, "c": "x", "d": [1, 2]}
    assert learner.decode_state(learner.encode_state(state)) == state
    for bad in ({"a": np.array([object()])}, {"a/b": 1}, {"a": {1: 2}}, _Opaque()):
        with pytest.raises(TypeError):
            learner.encode_state(bad)


# -- crafted run directories ------------------------------------------------------------------

class _Payload:
    """Unpickled, it creates ``marker`` (a pure-Python call: no shell)."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return pathlib.Path.touch, (pathlib.Path(self.marker),)


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """A small, complete run directory (three runs on the plant) to craft from."""
    out = tmp_path_factory.mktemp("real") / "run"
    plan(PlanConfig(path="cosine", plant="pinocchio", mismatch="friction", grid=(100, 120),
                    max_interactions=3, learner="topto-sarsa", marking="paper", out=str(out)))
    assert len(os.listdir(out / "interactions")) >= 2
    return out


def _checkpoints(out: pathlib.Path, names) -> list[pathlib.Path]:
    step1, learned, state = names
    files = [out / step1]
    for folder in sorted((out / "interactions").iterdir()):
        files.append(folder / learned)
    files.append(folder / state)              # the newest run keeps the state
    return files


def _legacy(out: pathlib.Path, marker: str) -> None:
    """topto 0.1.0's names, each a pickle that creates the marker (the new files removed)."""
    for file in _checkpoints(out, (STEP1_FILE, LEARNED_FILE, STATE_FILE)):
        file.unlink()
    for file in _checkpoints(out, LEGACY_FILES):
        file.write_bytes(pickle.dumps({"schema": 1, "topto_version": "0.1.0", "object": _Payload(marker)}))
    for name in ("plan.json", "summary.json"):      # as that release wrote them
        record = json.loads((out / name).read_text())
        record["topto_version"] = "0.1.0"
        (out / name).write_text(json.dumps(record))


def _object_npz(out: pathlib.Path, marker: str) -> None:
    """Today's names, each an .npz whose member is an object array (a pickle inside)."""
    for file in _checkpoints(out, (STEP1_FILE, LEARNED_FILE, STATE_FILE)):
        with np.load(file, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["checkpoint" if "step1" in file.name else "path"] = np.array([_Payload(marker)], dtype=object)
        np.savez(file, **arrays)


@pytest.mark.parametrize("craft, message", [
    (_legacy, r"was written by topto 0\.1\.0, whose checkpoints \(.*\.ckpt.*\) can run any code when opened"),
    (_object_npz, r"is not a topto checkpoint"),
])
@pytest.mark.parametrize("command", ["plan", "report"])
def test_a_crafted_run_directory_never_runs_its_payload(tmp_path, real_run, craft, message, command):
    marker = str(tmp_path / "MARKER")
    pickle.loads(pickle.dumps(_Payload(marker)))         # the payload is live ...
    assert os.path.exists(marker)
    os.unlink(marker)
    out = tmp_path / "run"
    shutil.copytree(real_run, out)
    craft(out, marker)
    args = ["plan", "--resume", str(out), "--no-figures"] if command == "plan" else ["report", str(out)]
    result = runner.invoke(app, args)
    assert not os.path.exists(marker), "a checkpoint was unpickled"    # ... and never ran
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in result.output, result.stderr
    assert __import__("re").search(message, lines[0]), lines[0]


def test_a_run_directory_of_todays_topto_passes_the_check_and_reports(tmp_path, real_run):
    out = tmp_path / "run"
    shutil.copytree(real_run, out)
    check_run_dir(str(out))
    result = runner.invoke(app, ["report", str(out)])
    assert result.exit_code == 0, result.output
    header = json.loads(str(np.load(out / STEP1_FILE, allow_pickle=False)["checkpoint"]))
    assert header["format"] == "topto-checkpoint" and header["state"]["learner"] == "topto-sarsa"
