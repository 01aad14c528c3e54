"""The run directory: what ``topto plan`` writes.

Files (CSV with one header row, one column per joint for each vector, in the
order given; angles in [rad], time in [s], torques in [N·m]):

- ``summary.json``: configuration and figures (schema in the README);
- ``path.csv``: ``s, q_<j>…, dq_<j>…, ddq_<j>…`` at the grid columns (dq = q', ddq = q'');
- ``trajectory.csv``: ``t, s, sd, sdd, q_<j>…, qd_<j>…, qdd_<j>…`` at the control period;
- ``measurement_step1.csv``: ``t, q_<j>…, tau_<j>…`` as measured on the plant.

Every file is written atomically (temporary file, fsync, rename), so a crash
leaves either the previous version or the new one, never half a file.
"""

from __future__ import annotations

import os
import time

import numpy as np

from topto.core.errors import ConfigError

__all__ = ["trajectory_columns", "new_run_dir", "prepare_out", "lock"]


def trajectory_columns(sample) -> list[tuple[str, np.ndarray]]:
    """The columns of a ``trajectory.csv``: ``t, s, sd, sdd, q_…, qd_…, qdd_…`` of a
    :class:`~topto.core.trajectory.TrajectorySample` [s, -, 1/s, 1/s², rad, rad/s, rad/s²]."""
    return [("t", sample.t), ("s", sample.s), ("sd", sample.sd), ("sdd", sample.sdd),
            ("q", sample.q), ("qd", sample.qd), ("qdd", sample.qdd)]


def new_run_dir(base: str = "runs", label: str = "plan") -> str:
    """A fresh folder ``base/<label>-YYYYmmdd-HHMMSS[-k]``."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = os.path.join(base, f"{label}-{stamp}")
    k = 1
    while os.path.exists(path):
        k += 1
        path = os.path.join(base, f"{label}-{stamp}-{k}")
    os.makedirs(path)
    return path


def prepare_out(out: str | None) -> str:
    """Create the run directory before any work, so a bad --out fails at once."""
    if out is None:
        try:
            return new_run_dir()
        except OSError as exc:
            raise ConfigError(f"cannot create a run directory under runs/: {exc.strerror or exc}; "
                              f"pass --out DIR") from None
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"--out {out} exists and is not a directory")
    try:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".topto-write-test")
        with open(probe, "w"):
            pass
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"cannot write the run directory {out}: {exc.strerror or exc}") from None
    return out


def lock(out: str):
    """Hold ``out/.topto.lock``: two processes never write one run directory at once."""
    import fcntl

    handle = open(os.path.join(out, ".topto.lock"), "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise ConfigError(f"{out} is in use by another topto process (a plan or a sweep case running); "
                          f"wait for it, or stop it first") from None
    return handle
