"""Durable runs: what a run directory keeps so that ``topto plan --resume`` continues exactly.

Besides the human-readable CSVs, a run directory holds:

- ``step1.ckpt``: step 1's learning result, with the learner's own state;
- ``interactions/NNN/`` for every complete run on the plant, committed as a whole:
  its files are written into ``interactions/.NNN.partial`` (each one fsynced) and
  the folder is then renamed to ``NNN``. A rename is atomic, so after a crash, a
  kill -9 or a power cut a run's folder either exists with every file or not at all.
  Each folder holds ``record.json`` (its ``summary.json`` entry), ``run.npz`` (the
  measurement, its violations and the states it marked, bit for bit),
  ``learned.ckpt`` (the learning result whose trajectory it ran) and
  ``state.ckpt`` (the learner's state, which relearning continues from: it can be
  tens of MB, so it is kept in the newest folder only).

A ``.ckpt`` file is a zlib-compressed pickle: read it only from run directories you
trust, as any pickle. It records the topto version and a fingerprint of the
problem (robot, path, limits, grid), and is refused when either differs from the
run being resumed, so two configurations are never mixed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pickle
import shutil
import zipfile
import zlib

import numpy as np

from topto import __version__
from topto.core.errors import ConfigError
from topto.core.files import atomic_write_bytes, fsync_dir

__all__ = ["CHECKPOINT_SCHEMA", "STEP1_FILE", "fingerprint", "save_learned", "save_state", "load_learned",
           "InteractionWriter", "committed_folders", "read_committed", "drop_partial", "write_run_arrays"]

CHECKPOINT_SCHEMA = 1
STEP1_FILE = "step1.ckpt"
LEARNED_FILE = "learned.ckpt"
STATE_FILE = "state.ckpt"
RUN_FILE = "run.npz"
RECORD_FILE = "record.json"
INTERACTIONS = "interactions"
_PARTIAL = ".partial"


def fingerprint(problem, robot, path_q: np.ndarray, limits: dict) -> str:
    """A digest of what learning depends on: robot, path samples, limits and the grid problem."""
    h = hashlib.sha256()
    h.update(robot.urdf_xml.encode("utf-8"))
    for array in (path_q, problem.grid.s, problem.grid.sd, problem.actions.lo, problem.actions.hi,
                  problem.feasible, *(limits[k] for k in sorted(limits))):
        a = np.ascontiguousarray(array)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_learned(file: str, learned, fingerprint: str, *, keep_state: bool = True) -> None:
    """Write a learning result (with the learner's state unless ``keep_state`` is False)."""
    if not keep_state:
        learned = dataclasses.replace(learned, state=None)
    _dump(file, learned, fingerprint)


def save_state(file: str, learned, fingerprint: str) -> None:
    """Write the learner's state of ``learned`` alone (what relearning continues from)."""
    _dump(file, learned.state, fingerprint)


def load_learned(file: str, fingerprint: str, learner: str, state_file: str | None = None):
    """The learning result in ``file`` (its state from ``state_file`` when given).

    Raises:
        ConfigError: the file is missing or unreadable, or belongs to another version,
            problem or learner.
    """
    result = _load(file, fingerprint)
    # The learner's registry name is in plan.json, which resume checked; a plugin's
    # LearnResult.learner may differ from it (an alias), so it is not compared here.
    if not hasattr(result, "path") or not hasattr(result, "T"):
        raise ConfigError(f"{file} holds no learning result (learner '{learner}')")
    if state_file is not None:
        result = dataclasses.replace(result, state=_load(state_file, fingerprint))
    return result


def _dump(file: str, obj, fingerprint: str) -> None:
    payload = {"schema": CHECKPOINT_SCHEMA, "topto_version": __version__, "fingerprint": fingerprint,
               "object": obj}
    # Level 1: a 35 MB Q table packs to ~3 MB in ~0.1 s; higher levels gain little.
    atomic_write_bytes(file, zlib.compress(pickle.dumps(payload, protocol=5), 1))


def _load(file: str, fingerprint: str):
    try:
        with open(file, "rb") as fh:
            payload = pickle.loads(zlib.decompress(fh.read()))
        schema, version, obj = payload["schema"], payload["topto_version"], payload["object"]
    except FileNotFoundError:
        raise ConfigError(f"{file} is missing: the run directory is incomplete") from None
    except Exception as exc:   # noqa: BLE001 — any unpickling failure means a bad file
        raise ConfigError(f"{file} is not a topto checkpoint ({type(exc).__name__})") from None
    if schema != CHECKPOINT_SCHEMA or version != __version__:
        raise ConfigError(f"{file} was written by topto {version} (checkpoint schema {schema}); this is "
                          f"topto {__version__} (schema {CHECKPOINT_SCHEMA}): resume it with that version, "
                          f"or start a new run with another --out")
    if payload.get("fingerprint") != fingerprint:
        raise ConfigError(f"{file} belongs to another problem: the robot, path, limits or grid changed "
                          f"since that run (a path or URDF file edited?); start a new run with another --out")
    return obj


def _folder(out: str, k: int) -> str:
    return os.path.join(out, INTERACTIONS, f"{k:03d}")


class InteractionWriter:
    """Writes one run's folder under a temporary name; :meth:`commit` makes it appear at once."""

    def __init__(self, out: str, k: int):
        self.final = _folder(out, k)
        self.folder = os.path.join(out, INTERACTIONS, f".{k:03d}{_PARTIAL}")
        if os.path.exists(self.final):
            raise ConfigError(f"{self.final} exists already: the run directory holds this run")
        shutil.rmtree(self.folder, ignore_errors=True)
        os.makedirs(self.folder)

    def path(self, name: str) -> str:
        return os.path.join(self.folder, name)

    def commit(self) -> str:
        fsync_dir(self.folder)
        os.rename(self.folder, self.final)
        fsync_dir(os.path.dirname(self.final))
        return self.final


def write_run_arrays(file: str, measurement, violations, marked: np.ndarray) -> None:
    """The measurement, its violations and the new marks, exactly (``run.npz``)."""
    import io

    buf = io.BytesIO()
    np.savez(buf, t=measurement.t, q=measurement.q, tau=measurement.tau,
             info=np.array(json.dumps(measurement.info, default=_jsonable)),
             ratio=violations.ratio, over=violations.over, segment=violations.segment,
             marked=np.argwhere(marked).astype(np.int64))
    atomic_write_bytes(file, buf.getvalue())


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def committed_folders(out: str) -> list[str]:
    """The complete runs' folders, in order; refuses a gap (a folder removed by hand)."""
    root = os.path.join(out, INTERACTIONS)
    if not os.path.isdir(root):
        return []
    names = sorted((n for n in os.listdir(root) if n.isdigit() and os.path.isdir(os.path.join(root, n))), key=int)
    for k, name in enumerate(names):
        if int(name) != k:
            raise ConfigError(f"{root} has run {name} but no run {k:03d}: the run directory was edited")
    return [os.path.join(root, n) for n in names]


def drop_partial(out: str) -> int:
    """Delete folders of runs that did not complete (killed mid-run); return how many."""
    root = os.path.join(out, INTERACTIONS)
    if not os.path.isdir(root):
        return 0
    stale = [n for n in os.listdir(root) if n.endswith(_PARTIAL)]
    for name in stale:
        shutil.rmtree(os.path.join(root, name), ignore_errors=True)
    return len(stale)


def read_committed(folder: str, grid_shape) -> dict:
    """One complete run's record, arrays and marks, as written by the loop."""
    from topto.updates.violations import Violations
    from topto.core.measurement import Measurement

    try:
        with open(os.path.join(folder, RECORD_FILE), encoding="utf-8") as fh:
            record = json.load(fh)
        with np.load(os.path.join(folder, RUN_FILE), allow_pickle=False) as z:
            measurement = Measurement(z["t"], z["q"], z["tau"], json.loads(str(z["info"])))
            violations = Violations(z["ratio"], z["over"], z["segment"])
            cells = z["marked"]
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{folder}: cannot read the run ({type(exc).__name__}: {exc}); "
                          f"the run directory was edited") from None
    marked = np.zeros(grid_shape, bool)
    if cells.size:
        if cells.ndim != 2 or cells.shape[1] != 2 or cells.min() < 0 or np.any(cells.max(axis=0) >= grid_shape):
            raise ConfigError(f"{folder}: marked states outside the {grid_shape[0]}x{grid_shape[1]} grid")
        marked[cells[:, 0], cells[:, 1]] = True
    return {"record": record, "measurement": measurement, "violations": violations, "marked": marked}
