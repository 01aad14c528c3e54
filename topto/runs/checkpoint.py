"""Durable runs: what a run directory keeps so that ``topto plan --resume`` continues exactly.

Besides the human-readable CSVs, a run directory holds:

- ``step1.npz``: step 1's learning result, with the learner's own state;
- ``interactions/NNN/`` for every complete run on the plant, committed as a whole:
  its files are written into ``interactions/.NNN.partial`` (each one fsynced) and
  the folder is then renamed to ``NNN``. A rename is atomic, so after a crash, a
  kill -9 or a power cut a run's folder either exists with every file or not at all.
  Each folder holds ``record.json`` (its ``summary.json`` entry), ``run.npz`` (the
  measurement, its violations and the states it marked, bit for bit),
  ``learned.npz`` (the learning result whose trajectory it ran) and
  ``state.npz`` (the learner's state, which relearning continues from: it can be
  tens of MB, so it is kept in the newest folder only).

A checkpoint (``step1.npz``, ``learned.npz``, ``state.npz``) is a NumPy ``.npz`` of
plain arrays (object arrays are neither written nor read) with one member
``checkpoint``, a JSON text: the format, the topto version, a fingerprint of the
problem (robot, path, limits, grid), the learning result's scalars and the
state's JSON scalars. Opening a run directory, even one from someone else, can
therefore never run code. A learner turns its state into arrays and back with :meth:`Learner.encode_state`
and :meth:`Learner.decode_state`; the class rebuilt is the learner's own, never
one named in a file. A state that cannot be encoded is recorded as such: the run
goes on, and resuming it is refused in one line.

A checkpoint is refused when its version or fingerprint differs from the run being
resumed, so two configurations are never mixed; a run directory of topto 0.1.0,
whose checkpoints were ``.ckpt`` files, is refused without opening them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
import zipfile

import numpy as np

from topto import __version__
from topto.core.errors import ConfigError, one_line
from topto.core.files import atomic_write_bytes, fsync_dir

__all__ = ["CHECKPOINT_SCHEMA", "read_checkpoint", "STEP1_FILE", "LEARNED_FILE", "STATE_FILE", "LEGACY_FILES", "fingerprint",
           "save_learned", "save_state", "load_learned", "check_run_dir", "refuse_legacy",
           "InteractionWriter", "committed_folders", "read_committed", "drop_partial", "write_run_arrays"]

#: 2: ``.npz`` with a JSON member (schema 1, topto 0.1.0: ``.ckpt``, never read).
CHECKPOINT_SCHEMA = 2
CHECKPOINT_FORMAT = "topto-checkpoint"
STEP1_FILE = "step1.npz"
LEARNED_FILE = "learned.npz"
STATE_FILE = "state.npz"
#: Checkpoints of topto 0.1.0: refused by name, never opened.
LEGACY_FILES = ("step1.ckpt", "learned.ckpt", "state.ckpt")
RUN_FILE = "run.npz"
RECORD_FILE = "record.json"
INTERACTIONS = "interactions"
_PARTIAL = ".partial"
#: The member of a checkpoint holding its JSON header.
_META = "checkpoint"
#: Prefix of the state's arrays in a checkpoint.
_STATE = "state."
#: The learning result's arrays; its other fields (but ``state``) are JSON scalars.
_RESULT_ARRAYS = ("path", "history")
#: Array fields of a learning result that may be None (absent from the file then).
_OPTIONAL_ARRAYS = ("refined_s", "refined_sd")


def fingerprint(problem, robot, path_q: np.ndarray, limits: dict) -> str:
    """A digest of what learning depends on: robot, path samples, limits and the grid problem."""
    h = hashlib.sha256()
    h.update(robot.urdf_xml.encode("utf-8"))
    for array in (path_q, problem.grid.s, problem.grid.sd, problem.actions.lo, problem.actions.hi,
                  problem.feasible, *(limits[k] for k in sorted(limits))):
        a = np.ascontiguousarray(array)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    if problem.moving_ends:         # (a rest-to-rest problem's digest is what it always was)
        h.update(np.asarray(problem.boundary, dtype=float).tobytes())
    return h.hexdigest()


def save_learned(file: str, learned, fingerprint: str, learner=None, *, keep_state: bool = True) -> None:
    """Write a learning result, with the learner's state unless ``keep_state`` is False.

    Args:
        learner: The :class:`~topto.learners.base.Learner` that encodes the state
            (needed only when a state is kept).
    """
    meta, arrays = {"kind": "learned", "result": {}}, {}
    for f in dataclasses.fields(learned):
        value = getattr(learned, f.name)
        if f.name == "state":
            continue
        if f.name in _OPTIONAL_ARRAYS:
            if value is not None:
                arrays[f.name] = np.asarray(value, dtype=float)
        elif f.name in _RESULT_ARRAYS:
            arrays[f.name] = np.asarray(value)
        else:
            meta["result"][f.name] = value.item() if isinstance(value, np.generic) else value
    state = learned.state if keep_state else None
    meta["state"] = _encode(state, learner, arrays)
    _dump(file, meta, arrays, fingerprint)


def save_state(file: str, learned, fingerprint: str, learner) -> None:
    """Write the learner's state of ``learned`` alone (what relearning continues from),
    encoded by ``learner`` (:meth:`~topto.learners.base.Learner.encode_state`)."""
    arrays: dict = {}
    meta = {"kind": "state", "state": _encode(learned.state, learner, arrays)}
    _dump(file, meta, arrays, fingerprint)


def load_learned(file: str, fingerprint: str, learner, state_file: str | None = None):
    """The learning result in ``file`` (its state from ``state_file`` when given).

    Args:
        learner: The :class:`~topto.learners.base.Learner` of the run, which decodes
            the state (:meth:`~topto.learners.base.Learner.decode_state`).

    Raises:
        ConfigError: the file is missing or unreadable, belongs to another version,
            problem or learner, or its learner's state could not be saved.
    """
    meta, arrays = _load(file, fingerprint, "learned")
    try:
        fields = {f.name for f in dataclasses.fields(_learn_result())} - {"state"}
        values = dict(meta["result"])
        if not set(values) <= fields or not set(_RESULT_ARRAYS) <= set(arrays):
            raise ValueError("unknown or missing fields")
        path = arrays["path"]
        if path.ndim != 1 or path.dtype.kind not in "iu" or (path.size and path.min() < 0):
            raise ValueError("path is not velocity indices")
        if not isinstance(values.get("T"), (int, float)) or isinstance(values.get("T"), bool):
            raise ValueError("T is not a number")
        window = values.get("window", 0.0)
        if isinstance(window, bool) or not isinstance(window, (int, float)) or not 0.0 <= window < np.inf or \
                0.0 < window < 1e-6:
            raise ValueError("window is not 0 or a number ≥ 1e-6 s")
        if window > 0.0 and not {"refined_s", "refined_sd"} <= set(arrays):
            raise ValueError("an averaged time law without its refined law")
        optional = {k: arrays[k] for k in _OPTIONAL_ARRAYS if k in arrays}
        if optional and (len(optional) != 2 or optional["refined_s"].shape != optional["refined_sd"].shape
                         or optional["refined_s"].ndim != 1 or optional["refined_s"].dtype.kind != "f"
                         or optional["refined_sd"].dtype.kind != "f"):
            raise ValueError("the refined time law is not two float vectors of one length")
        if optional and not (np.all(np.isfinite(optional["refined_sd"])) and np.all(optional["refined_sd"] >= 0.0)):
            raise ValueError("the refined time law's ṡ is not finite and ≥ 0")
        result = _learn_result()(**values, **{k: arrays[k] for k in _RESULT_ARRAYS}, **optional)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{file} holds no learning result of learner '{learner.name}' ({exc})") from None
    # A result records the learner that made it (its own name, whatever the registry calls it):
    # one of another learner copied in (same problem, same fingerprint) is not this run's.
    if result.learner != learner.name:
        raise ConfigError(f"{file} was learnt by '{one_line(str(result.learner), 40)}', not by this run's "
                          f"learner '{learner.name}': the run directory was edited")
    if state_file is not None:
        meta, arrays = _load(state_file, fingerprint, "state")
    state = _decode(meta.get("state"), arrays, learner, state_file or file)
    return dataclasses.replace(result, state=state)


def _learn_result():
    from topto.learners.base import LearnResult

    return LearnResult


def _encode(state, learner, arrays: dict) -> dict:
    """The JSON entry of ``state``; its arrays go into ``arrays`` (a state that cannot be
    encoded is recorded as such: the run goes on, its resume is refused)."""
    if state is None:
        return {"kind": "none"}
    if learner is None:
        raise TypeError("a learner state is kept only with the learner that encodes it")
    try:
        encoded = learner.encode_state(state)
        from topto.learners.base import _state_name, _state_value

        encoded = {_state_name(k): _state_value(k, v) for k, v in encoded.items()}
        json.dumps({k: v for k, v in encoded.items() if not isinstance(v, np.ndarray)})
    except (TypeError, ValueError) as exc:
        return {"kind": "unencodable", "learner": learner.name, "why": " ".join(str(exc).split())[:300]}
    scalars = {}
    for name, value in encoded.items():
        if isinstance(value, np.ndarray):
            arrays[_STATE + name] = value
        else:
            scalars[name] = value
    return {"kind": "encoded", "learner": learner.name, "scalars": scalars}


def _decode(entry, arrays: dict, learner, file: str):
    kind = entry.get("kind") if isinstance(entry, dict) else None
    if kind == "none":
        return None
    if kind == "unencodable":
        raise ConfigError(f"{file}: the state of learner '{learner.name}' could not be saved as plain arrays "
                          f"({one_line(entry.get('why'))}), so this run cannot be resumed; start a new run "
                          f"with another --out")
    if kind != "encoded" or not isinstance(entry.get("scalars"), dict):
        raise ConfigError(f"{file} is not a topto checkpoint (no learner state entry)")
    if entry.get("learner") != learner.name:
        raise ConfigError(f"{file} holds a state of learner '{one_line(entry.get('learner'))}', "
                          f"not of '{learner.name}'; start a new run with another --out")
    values = {k[len(_STATE):]: v for k, v in arrays.items() if k.startswith(_STATE)}
    for name, value in entry["scalars"].items():
        if name in values:
            raise ConfigError(f"{file} is not a topto checkpoint (state value '{one_line(name)}' given twice)")
        values[name] = value
    try:
        return learner.decode_state(values)
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise ConfigError(f"{file}: not a state of learner '{learner.name}' ({one_line(exc)}); "
                          f"the run directory was edited") from None


def _dump(file: str, meta: dict, arrays: dict, fingerprint: str) -> None:
    header = {"format": CHECKPOINT_FORMAT, "schema": CHECKPOINT_SCHEMA, "topto_version": __version__,
              "fingerprint": fingerprint, **meta}
    buf = io.BytesIO()
    # Level 1: a 35 MB Q table packs to ~3 MB in ~0.1 s; higher levels gain little.
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name, array in ((_META, np.array(json.dumps(header))), *arrays.items()):
            with zf.open(name + ".npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(array), allow_pickle=False)
    atomic_write_bytes(file, buf.getvalue())


def read_checkpoint(file: str, kind: str = "learned") -> tuple[dict, dict]:
    """The JSON header and the arrays of checkpoint ``file`` of ``kind``, for reading only (an
    export): its schema is checked, not the topto version or the problem it was learnt on."""
    return _load(file, None, kind)


def _load(file: str, fingerprint: str | None, kind: str) -> tuple[dict, dict]:
    """The JSON header and the arrays of checkpoint ``file``, checked against this topto
    and problem (``fingerprint``; None: the schema only, for reading). Nothing in the file can
    run: object arrays are refused and the header is JSON."""
    try:
        if not zipfile.is_zipfile(file):
            raise ValueError("not an .npz")
        # No pickle, ever (allow_pickle=False): unpickling a file can run any code it names.
        with np.load(file, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        meta = arrays.pop(_META)
        if meta.dtype.kind != "U" or meta.ndim != 0:
            raise ValueError("no JSON header")
        meta = json.loads(str(meta))
        if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
            raise ValueError("not a topto checkpoint header")
        schema, version = meta.get("schema"), meta.get("topto_version")
    except FileNotFoundError:
        raise ConfigError(f"{file} is missing: the run directory is incomplete") from None
    except Exception as exc:   # noqa: BLE001 — any failure to read means a bad file (nothing runs)
        raise ConfigError(f"{file} is not a topto checkpoint ({type(exc).__name__}: {one_line(exc, 120)})") from None
    if schema != CHECKPOINT_SCHEMA or (fingerprint is not None and version != __version__):
        raise ConfigError(f"{file} was written by topto {one_line(version, 40)} (checkpoint schema "
                          f"{one_line(schema, 20)}); this is topto {__version__} (schema {CHECKPOINT_SCHEMA}): "
                          f"resume it with that version, or start a new run with another --out")
    if fingerprint is not None and meta.get("fingerprint") != fingerprint:
        raise ConfigError(f"{file} belongs to another problem: the robot, path, limits or grid changed "
                          f"since that run (a path or URDF file edited?); start a new run with another --out")
    if meta.get("kind") != kind:
        raise ConfigError(f"{file} is not a topto checkpoint of a {'learning result' if kind == 'learned' else 'state'}")
    return meta, arrays


def _written_by(out: str) -> str:
    """``topto X`` from plan.json or summary.json (JSON only), or ``an older topto``."""
    for name in ("plan.json", "summary.json"):
        try:
            with open(os.path.join(out, name), encoding="utf-8") as fh:
                version = json.load(fh).get("topto_version")
        except (OSError, ValueError, AttributeError, RecursionError):
            continue
        if isinstance(version, str) and version:
            return f"topto {one_line(version, 40)}"
    return "an older topto"


def _legacy_files(out: str) -> list[str]:
    found = [n for n in LEGACY_FILES if os.path.exists(os.path.join(out, n))]
    root = os.path.join(out, INTERACTIONS)
    if os.path.isdir(root):
        for folder in sorted(os.listdir(root)):
            found += [os.path.join(INTERACTIONS, folder, n) for n in LEGACY_FILES
                      if os.path.exists(os.path.join(root, folder, n))]
    return found


def refuse_legacy(out: str) -> None:
    """ConfigError, in one line naming the version that wrote it, if ``out`` holds
    checkpoints of topto 0.1.0 (``.ckpt``); they are never opened."""
    found = _legacy_files(out)
    if found:
        more = f" and {len(found) - 1} more" if len(found) > 1 else ""
        raise ConfigError(f"{out} was written by {_written_by(out)}, whose checkpoints ({found[0]}{more}) can run "
                          f"any code when opened, so this topto {__version__} never opens them; resume it with that version if you trust it, or start a new run with another --out")


def check_run_dir(out: str) -> None:
    """ConfigError unless every checkpoint and run file of ``out`` is safe to read: no
    ``.ckpt`` files of topto 0.1.0, and ``.npz`` files of plain arrays only (headers read, no data)."""
    refuse_legacy(out)
    files = [os.path.join(out, STEP1_FILE)]
    root = os.path.join(out, INTERACTIONS)
    if os.path.isdir(root):
        for folder in sorted(os.listdir(root)):
            files += [os.path.join(root, folder, n) for n in (LEARNED_FILE, STATE_FILE, RUN_FILE)]
    for file in files:
        if os.path.exists(file):
            why = _unsafe_npz(file)
            if why:
                raise ConfigError(f"{file} is not a topto checkpoint: {why}; it is not opened (the run "
                                  f"directory was edited, or not written by topto)")


def _unsafe_npz(file: str) -> str | None:
    """Why ``file`` is not an .npz of plain arrays (None if it is); reads the array headers only."""
    fmt = np.lib.format
    try:
        with zipfile.ZipFile(file) as zf:
            for name in zf.namelist():
                with zf.open(name) as fh:
                    version = fmt.read_magic(fh)
                    if version == (1, 0):
                        dtype = fmt.read_array_header_1_0(fh)[2]
                    elif version == (2, 0):
                        dtype = fmt.read_array_header_2_0(fh)[2]
                    else:
                        return f"member {name} has .npy format {version}"
                if dtype.hasobject:
                    return f"member {name} is an array of Python objects (which could run code)"
    except Exception as exc:   # noqa: BLE001 — any failure to read means a bad file (nothing runs)
        return f"{type(exc).__name__}: {one_line(exc, 120)}"
    return None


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
    """The complete runs' folders, in order; refuses a gap (a folder removed by hand) and a
    run directory of topto 0.1.0 (``.ckpt`` checkpoints, see :func:`refuse_legacy`)."""
    refuse_legacy(out)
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
            info = json.loads(str(z["info"]))
            if not isinstance(record, dict) or not isinstance(info, dict):
                raise ValueError("record.json and the measurement's info must be JSON objects")
            measurement = Measurement(z["t"], z["q"], z["tau"], info)
            violations = Violations(z["ratio"], z["over"], z["segment"])
            cells = z["marked"]
            if cells.dtype.kind not in "iu":
                raise ValueError(f"marked states are {cells.dtype} numbers, not grid indices")
    except (OSError, ValueError, KeyError, TypeError, EOFError, RecursionError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{folder}: cannot read the run ({type(exc).__name__}: {exc}); "
                          f"the run directory was edited") from None
    marked = np.zeros(grid_shape, bool)
    if cells.size:
        if cells.ndim != 2 or cells.shape[1] != 2 or cells.min() < 0 or np.any(cells.max(axis=0) >= grid_shape):
            raise ConfigError(f"{folder}: marked states outside the {grid_shape[0]}x{grid_shape[1]} grid")
        marked[cells[:, 0], cells[:, 1]] = True
    return {"record": record, "measurement": measurement, "violations": violations, "marked": marked}
