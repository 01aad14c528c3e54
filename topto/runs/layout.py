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

__all__ = ["trajectory_columns", "new_run_dir"]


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
