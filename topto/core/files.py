"""Files written whole or not at all: atomic text, bytes, JSON and CSV (plants and runs use them).

Every file is written atomically (temporary file, fsync, rename), so a crash
leaves either the previous version or the new one, never half a file. CSV files
have one header row and one column per joint for each vector.
"""

from __future__ import annotations

import io
import json
import os
import tempfile

import numpy as np

__all__ = ["atomic_write", "atomic_write_bytes", "fsync_dir", "write_json", "write_csv", "csv_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: The process's umask, read once at import (reading it means setting it).
_UMASK = _umask()


def atomic_write(path: str, data: str) -> None:
    """Write ``data`` (text, UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, data.encode("utf-8"))


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: temporary file, fsync, rename, fsync of the folder."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        # mkstemp makes the file 0600; a run directory is read by the whole team (umask decides).
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    fsync_dir(folder)


def fsync_dir(folder: str) -> None:
    """Make the entries of ``folder`` (a rename into it) durable; a no-op where unsupported."""
    try:
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def write_json(path: str, obj) -> None:
    atomic_write(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_csv(path: str, columns: list[tuple[str, np.ndarray]], joint_names, fmt: str = "%.10g") -> None:
    """Write named columns; a 2-D block ``(K, dof)`` expands to ``<name>_<joint>`` columns."""
    atomic_write(path, csv_text(columns, joint_names, fmt))


def csv_text(columns: list[tuple[str, np.ndarray]], joint_names, fmt: str = "%.10g") -> str:
    """The text :func:`write_csv` writes (one header row; ``%.17g`` keeps every bit of a float)."""
    header, blocks = [], []
    for name, values in columns:
        values = np.asarray(values, dtype=float)
        if values.ndim == 1:
            header.append(name)
            blocks.append(values[:, None])
        else:
            header.extend(f"{name}_{j}" for j in joint_names)
            blocks.append(values)
    table = np.hstack(blocks)
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
    np.savetxt(buf, table, delimiter=",", fmt=fmt)
    return buf.getvalue()
