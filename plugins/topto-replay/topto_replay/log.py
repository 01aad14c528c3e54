"""Reading and checking a measured-torque log (``torques.csv``, format in :mod:`topto_replay.plant`)."""

from __future__ import annotations

import numpy as np

from topto.core.checks import parse_number
from topto.core.errors import PlantError, read_text

__all__ = ["read_torque_log"]

#: Torques above this multiple of the limit mean the log is not in N·m (mN·m, raw counts…).
UNIT_FACTOR = 20.0


def read_torque_log(path: str, joint_names, duration: float, max_gap_s: float, torque_limit=None,
                    period: float = 1e-3):
    """``(t [s], tau [N·m] (K, dof), q [rad] (K, dof) or None, samples left out)`` from ``path``.

    Samples before 0 or after ``duration`` + one period are left out (and counted):
    they are the robot waiting or holding, not the trajectory. Every problem is a
    one-line :class:`~topto.core.errors.PlantError` naming the file and what is wrong:
    missing columns, non-numbers, NaN, times that do not increase or look like
    milliseconds, a log that does not cover ``[0, duration]`` or has a gap over
    ``max_gap_s``, torques over 20× ``torque_limit`` (wrong unit). A byte-order mark,
    quoted header names and a trailing comma on every line are accepted.
    """
    text = read_text(path, "torque log", PlantError).lstrip("\ufeff")     # a spreadsheet's BOM
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 3:
        raise PlantError(f"{path}: a torque log needs a header and at least 2 samples")
    header = [h.strip().strip("'\"") for h in lines[0].split(",")]
    trailing = header[-1] == ""             # "t,tau_a,tau_b," : a trailing comma on every row
    if trailing:
        header = header[:-1]
    column = {name: i for i, name in enumerate(header)}
    missing = [c for c in ["t", *(f"tau_{j}" for j in joint_names)] if c not in column]
    if missing:
        raise PlantError(f"{path}: missing column(s) {', '.join(missing)} (the header has {len(header)} columns)")
    positions = [f"q_{j}" for j in joint_names]
    used = ["t", *(f"tau_{j}" for j in joint_names), *(positions if all(c in column for c in positions) else [])]
    twice = [c for c in used if header.count(c) > 1]
    if twice:
        raise PlantError(f"{path}: column {twice[0]} appears {header.count(twice[0])} times: which one is measured?")
    index = [column[c] for c in used]       # other columns are the user's: never read as numbers
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        if trailing and cells and not cells[-1].strip():
            cells = cells[:-1]
        if len(cells) != len(header):
            raise PlantError(f"{path}: row {number} has {len(cells)} values, the header {len(header)}")
        try:
            rows.append([parse_number(cells[i]) for i in index])
        except ValueError:
            bad = next(c for c, i in zip(used, index, strict=True) if not _is_float(cells[i]))
            raise PlantError(f"{path}: row {number}, column {bad} is not a number") from None
    table = np.array(rows)
    column = {name: k for k, name in enumerate(used)}
    if not np.all(np.isfinite(table)):
        row, col = np.argwhere(~np.isfinite(table))[0]
        raise PlantError(f"{path}: row {row + 2}, column {used[col]} is not finite")
    t = table[:, column["t"]]
    steps = np.diff(t)
    if np.any(steps <= 0):
        row = int(np.argmax(steps <= 0)) + 3
        raise PlantError(f"{path}: times must increase (row {row}); t is in seconds from the first setpoint")
    if duration > 0 and t[-1] > 100 * duration and t[-1] > 1.0:
        raise PlantError(f"{path}: the log lasts {t[-1]:.4g}, the trajectory {duration:.4g} s: "
                         f"are the times in milliseconds? t is in seconds")
    # Samples before the first setpoint or after the end (the robot waiting, or held at
    # the goal) are not of the trajectory: they are left out, and counted.
    keep = (t >= -1e-9) & (t <= duration + period + 1e-9)
    outside = int(np.count_nonzero(~keep))
    table, t = table[keep], t[keep]
    if t.size < 2 or t[0] > period + 1e-9 or t[-1] < duration - period - 1e-9:
        span = f"{t[0]:.4g}…{t[-1]:.4g} s" if t.size else "nothing"
        raise PlantError(f"{path}: the log covers {span} of the trajectory's 0…{duration:.4g} s "
                         f"(t in seconds from the first setpoint)")
    steps = np.diff(t)
    if steps.max() > max_gap_s + 1e-12:
        at = int(np.argmax(steps))
        raise PlantError(f"{path}: {steps[at]:.4g} s without a sample after t = {t[at]:.4g} s "
                         f"(max_gap_s {max_gap_s:g}): a violation there would go unseen")
    tau = table[:, [column[f"tau_{j}"] for j in joint_names]]
    q = table[:, [column[c] for c in positions]] if all(c in column for c in positions) else None
    if torque_limit is not None:
        ratio = np.max(np.abs(tau), axis=0) / np.asarray(torque_limit, dtype=float)
        worst = int(np.argmax(ratio))
        if ratio[worst] > UNIT_FACTOR:
            raise PlantError(f"{path}: tau_{joint_names[worst]} reaches {ratio[worst]:.3g}× its limit: "
                             f"is the log in N·m?")
    return t, tau, q, outside


def _is_float(text: str) -> bool:
    try:
        parse_number(text)
    except ValueError:
        return False
    return True
