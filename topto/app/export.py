"""``topto export``: a run's trajectory in the formats controllers and scripts read.

The trajectory is rebuilt exactly as the run executed it: the time law stored in the
run's checkpoint (``interactions/<k>/learned.npz``: velocity indices on the grid, or the
refined law ``s, ṡ``) on the path, built from the run directory's own ``robot.urdf`` and
the path recorded in ``summary.json`` (a registered name, or a waypoint file). It is
checked against the run's own ``trajectory.csv`` (so a path file edited since is refused),
sampled with :meth:`Trajectory.at <topto.core.trajectory.Trajectory.at>` at the export rate,
checked against the run's velocity and acceleration limits, and written atomically.

Formats:

- ``ros2-yaml``, ``ros2-json``: a ``trajectory_msgs/msg/JointTrajectory`` with the message's
  own field names (``header``, ``joint_names``, ``points`` with ``positions`` [rad],
  ``velocities`` [rad/s], ``accelerations`` [rad/s²], ``effort`` (empty) and
  ``time_from_start`` ``{sec, nanosec}``);
- ``csv``, ``npz``: the columns of ``trajectory.csv`` (``t, s, sd, sdd, q_<j>, qd_<j>, qdd_<j>``
  [s, -, 1/s, 1/s², rad, rad/s, rad/s²]) and ``tau_<j>`` [N·m], the run's measured torques
  interpolated linearly onto the export times (NaN outside the measured time span).

Nothing here opens a plant, a simulator or a bus.
"""

from __future__ import annotations

import io
import json
import math
import os
import zipfile
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from topto.core.checks import check_number
from topto.core.errors import ConfigError, LearningError, ToptoError, first_line, one_line, read_text
from topto.core.files import atomic_write_bytes, csv_text
from topto.core.jerk import jerk_of
from topto.core.problem import available_memory, boundary_velocities
from topto.core.safety import MAX_SAMPLES, SafetyError, check_sample_count
from topto.core.trajectory import Trajectory, TrajectorySample
from topto.runs.checkpoint import STEP1_FILE, committed_folders, read_checkpoint
from topto.runs.layout import trajectory_columns

__all__ = ["FORMATS", "MAX_RATE", "RunTrajectory", "ExportResult", "export", "load_run_trajectory",
           "export_sample", "check_limits", "measured_torque", "table_columns", "ros2_message", "ros2_yaml",
           "ros2_json", "npz_bytes", "render"]

#: The formats of ``--format``.
FORMATS = ("ros2-yaml", "ros2-json", "csv", "npz")
#: Highest export rate [Hz]: one sample per microsecond keeps ``time_from_start`` strictly
#: increasing in whole nanoseconds.
MAX_RATE = 1e6
#: ``summary.json`` schema this reader knows (:data:`topto.runs.summary.SUMMARY_SCHEMA`).
_SUMMARY_SCHEMA = 2
#: How far an export time may lie outside the measured span and still count as measured [s].
_COVER_SLACK = 1e-9
#: Agreement demanded between the rebuilt trajectory and the run's ``trajectory.csv``
#: (written with 10 significant digits).
_RTOL, _ATOL = 1e-8, 1e-12


@dataclass(frozen=True)
class RunTrajectory:
    """One run's trajectory rebuilt from a run directory.

    Attributes:
        run_dir: The run directory.
        k: The run (``interactions/<k>/``; 0 is step 1's trajectory).
        final: Whether it is the run that ended the loop (``summary.json``'s ``final``).
        trajectory: The time law on the path.
        joint_names: Joint order of every vector.
        control_period: The run's control period [s].
        velocity, acceleration: Joint limits [rad/s], [rad/s²], shape ``(dof,)``.
        jerk: Joint jerk limits [rad/s³], shape ``(dof,)``, or None (the run had none).
        measured_t, measured_tau: What the plant measured on this run: times [s] ``(K,)`` and
            torques [N·m] ``(K, dof)``; None when the trajectory was not run on the plant.
    """

    run_dir: str
    k: int
    final: bool
    trajectory: Trajectory
    joint_names: tuple[str, ...]
    control_period: float
    velocity: np.ndarray
    acceleration: np.ndarray
    measured_t: np.ndarray | None = None
    measured_tau: np.ndarray | None = None
    jerk: np.ndarray | None = None


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export` wrote: the file, its format, the run, the rate [Hz], the points, T [s],
    whether measured torques are in it and the boundary velocities ṡ(0), ṡ(1) [1/s]."""

    file: str
    format: str
    k: int
    final: bool
    rate: float
    points: int
    duration: float
    torques: bool
    boundary: tuple[float, float] = (0.0, 0.0)


def export(run_dir: str, fmt: str, output: str, *, rate: float | None = None, run: int | None = None,
           registry=None) -> ExportResult:
    """Write run ``run``'s trajectory (default: the final one) of ``run_dir`` to ``output``.

    Args:
        run_dir: A run directory written by ``topto plan``.
        fmt: One of :data:`FORMATS`.
        output: The file to write (atomically: whole or not at all).
        rate: Sample rate [Hz], in (0, :data:`MAX_RATE`]; None: the run's control period.
        run: The run to export (0: step 1's trajectory); None: the final run.
        registry: Plugin registry for the robot and path names (default: the installed plugins).

    Raises:
        ConfigError: bad input (not a run directory, no such run, no final trajectory yet,
            unknown format, bad rate, unwritable ``output``).
        SafetyError: a sample is over a velocity, acceleration or jerk limit (nothing is written).
    """
    fmt = check_format(fmt)
    output = check_output(output)
    dt = None if rate is None else 1.0 / check_rate(rate)
    rt = load_run_trajectory(run_dir, run, registry)
    sample, dt = export_sample(rt, dt)
    check_limits(sample, rt, 1.0 / dt)
    data = render(fmt, sample, rt)
    try:
        atomic_write_bytes(output, data)
    except OSError as exc:
        raise ConfigError(f"cannot write {output}: {exc.strerror or exc}") from None
    return ExportResult(output, fmt, rt.k, rt.final, 1.0 / dt, int(sample.t.size), rt.trajectory.duration,
                        fmt in ("csv", "npz") and rt.measured_t is not None,
                        (float(rt.trajectory.sd[0]), float(rt.trajectory.sd[-1])))


# Checks of the command's values -------------------------------------------------------------

def check_format(fmt) -> str:
    """``fmt`` if it is one of :data:`FORMATS`, else ConfigError naming them."""
    if fmt not in FORMATS:
        raise ConfigError(f"unknown export format {str(fmt)!r} (known: {', '.join(FORMATS)})")
    return fmt


def check_rate(rate) -> float:
    """The export rate [Hz], a number in (0, :data:`MAX_RATE`]."""
    return check_number(rate, "--rate", 0, MAX_RATE, lo_open=True, unit="Hz")


def check_output(output) -> str:
    """``output`` if a file can be written there: its name not taken by a folder, its folder not a file
    (a missing folder is made, as :func:`~topto.core.files.atomic_write_bytes` does)."""
    if not isinstance(output, str) or not output.strip():
        raise ConfigError("-o needs a file name")
    if os.path.isdir(output):
        raise ConfigError(f"cannot write {output}: it is a directory")
    folder = os.path.dirname(os.path.abspath(output))
    while not os.path.exists(folder) and os.path.dirname(folder) != folder:
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise ConfigError(f"cannot write {output}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write {output}: {folder} is not writable")
    return output


# Reading the run directory ------------------------------------------------------------------

def read_json(file: str, what: str):
    """The JSON value of a run directory's ``file``; ConfigError (one line) if unreadable."""
    text = read_text(file, what, ConfigError)
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ConfigError(f"{file} is damaged: not JSON ({first_line(exc)})") from None


def read_summary(run_dir: str) -> dict:
    """``summary.json`` of ``run_dir``, after checking that it is a run directory."""
    if not os.path.isdir(run_dir):
        raise ConfigError(f"{run_dir}: no such run directory")
    file = os.path.join(run_dir, "summary.json")
    if not os.path.isfile(file):
        raise ConfigError(f"{run_dir} is not a run directory of topto plan (no summary.json)")
    summary = read_json(file, "run summary")
    if not isinstance(summary, dict):
        raise ConfigError(f"{file} is damaged: not a JSON object")
    if summary.get("schema") != _SUMMARY_SCHEMA:
        raise ConfigError(f"{file} was written by topto {one_line(summary.get('topto_version'), 40)} "
                          f"(summary schema {one_line(summary.get('schema'), 40)}); "
                          f"this topto exports schema {_SUMMARY_SCHEMA}")
    return summary


def _field(summary: dict, key: str, kind, file: str):
    value = summary.get(key)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ConfigError(f"{file} is damaged: '{key}' is missing or of the wrong kind")
    return value


def _limits(summary: dict, dof: int, file: str) -> tuple[np.ndarray, np.ndarray]:
    """The run's velocity [rad/s] and acceleration [rad/s²] limits from ``summary.json``."""
    limits = _field(summary, "limits", dict, file)
    velocity, acceleration = (_limit(limits, key, dof, file) for key in ("velocity", "acceleration"))
    assert velocity is not None and acceleration is not None
    return velocity, acceleration


def _jerk_limit(summary: dict, dof: int, file: str) -> np.ndarray | None:
    """The run's jerk limits [rad/s³] from ``summary.json``, or None when it had none."""
    return _limit(_field(summary, "limits", dict, file), "jerk", dof, file, optional=True)


def _limit(limits: dict, key: str, dof: int, file: str, optional: bool = False) -> np.ndarray | None:
    """``limits[key]`` as ``dof`` positive numbers (None for an ``optional`` key the run has not)."""
    if optional and limits.get(key) is None:
        return None
    try:
        values = np.asarray(limits.get(key), dtype=float)
    except (TypeError, ValueError):
        values = np.zeros(0)
    if values.shape != (dof,) or not np.all(values > 0):
        raise ConfigError(f"{file} is damaged: limits.{key} is not {dof} positive numbers")
    return values


def select_run(run_dir: str, summary: dict, run: int | None) -> tuple[int, bool, str | None]:
    """The run to export: ``(k, is the final one, its folder or None for step 1 not run on the plant)``."""

    folders = committed_folders(run_dir)           # refuses a gap and a topto 0.1.0 directory
    final = summary.get("final")
    final_k = None
    if isinstance(final, dict) and "T" in final and isinstance(final.get("interactions"), int):
        final_k = final["interactions"] - 1
    span = f"its runs are 0–{len(folders) - 1}" if folders else "it holds no complete run yet"
    if run is None:
        if final_k is None:
            status = final.get("status") if isinstance(final, dict) else None
            raise ConfigError(f"{run_dir} has no final trajectory yet (final status: "
                              f"{one_line(status or 'none', 40)}); export one of its runs with --run K ({span})")
        k = final_k
    else:
        k = check_number(run, "--run", 0, integer=True)
    if k < len(folders):
        return k, k == final_k, folders[k]
    if k == 0 and not folders and os.path.isfile(os.path.join(run_dir, STEP1_FILE)):
        return 0, False, None                      # step 1 learnt, not (yet) run on the plant
    if run is None:
        raise ConfigError(f"{run_dir} is damaged: summary.json's final run {k} has no folder interactions/{k:03d}")
    raise ConfigError(f"{run_dir} has no run {k}: {span}")


def time_law(file: str, summary: dict, path, where: str) -> Trajectory:
    """The trajectory of the learning result in ``file`` on ``path``, as
    :meth:`LearnResult.trajectory <topto.learners.base.LearnResult.trajectory>` builds it: the refined
    law ``s, ṡ`` if stored, else the velocity index of each column on the run's grid."""
    from topto.core.grid import PhaseGrid
    from topto.learners.base import LearnResult

    meta, arrays = read_checkpoint(file, "learned")
    grid_nm = summary.get("grid")
    sd_max = summary.get("sd_max")
    try:
        n, m = (int(v) for v in grid_nm)
        grid = PhaseGrid.uniform(n, m, float(sd_max))     # build_problem's grid (sd_max is its top row)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} is damaged: 'grid' or 'sd_max' is not a phase grid") from None
    try:
        index = arrays["path"]
        if index.shape != (n,) or index.dtype.kind not in "iu" or index.min() < 0 or index.max() >= m:
            raise ValueError(f"not {n} velocity indices of a {n}x{m} grid")
        refined = {k: np.asarray(arrays[k], dtype=float) for k in ("refined_s", "refined_sd") if k in arrays}
        if len(refined) == 1:
            raise ValueError("half a refined time law")
        result = meta.get("result") if isinstance(meta.get("result"), dict) else {}
        window = result.get("window", 0.0)
        if isinstance(window, bool) or not isinstance(window, (int, float)) or not 0.0 <= window < np.inf:
            raise ValueError("its averaging window is not a number ≥ 0")
        if window > 0.0 and not refined:
            raise ValueError("an averaged time law without its refined law")
        learned = LearnResult(str(result.get("learner", "")), index, float(result.get("T", 0.0)),
                              str(result.get("status", "")), **refined, window=float(window))
        # (a run from before they were recorded has none: from rest to rest)
        boundary = boundary_velocities(summary.get("boundary_velocity", [0.0, 0.0]))
        return learned.trajectory(SimpleNamespace(grid=grid, boundary=boundary), path)
    except (KeyError, TypeError, ValueError, LearningError) as exc:
        raise ConfigError(f"{file} holds no time law of this run ({first_line(exc)}); the run directory was edited"
                          ) from None


def rebuild_robot(run_dir: str, summary: dict, registry):
    """The robot from the run directory's own ``robot.urdf`` (a registered robot keeps its spec:
    tool frame, locked joints, IK seed), so the export needs none of the original files; its
    joints must be ``summary.json``'s ``joint_names``."""
    from topto.robots.robot import Robot

    urdf = os.path.join(run_dir, "robot.urdf")
    if not os.path.isfile(urdf):
        raise ConfigError(f"{run_dir} has no robot.urdf: step 1 was not recorded (the run directory is incomplete)")
    name = _field(summary, "robot", str, os.path.join(run_dir, "summary.json"))
    spec = None
    if not _robot_was_a_file(run_dir) and name in registry.names("robot"):
        spec = registry.get("robot", name)
    if spec is None:
        robot = Robot(urdf, name=name)
    else:
        robot = Robot(urdf, name=spec.name, tool_frame=spec.tool_frame, locked_joints=spec.locked_joints, spec=spec)
    names = summary.get("joint_names")
    if names != list(robot.joint_names):
        raise ConfigError(f"{run_dir}/robot.urdf has joints {list(robot.joint_names)}, summary.json "
                          f"{one_line(names, 200)}: the run directory was edited")
    return robot


def _robot_was_a_file(run_dir: str) -> bool:
    """Whether ``plan.json`` names the robot by a URDF file (as ``load_robot`` tells a file from a name)."""
    try:
        with open(os.path.join(run_dir, "plan.json"), encoding="utf-8") as fh:
            robot = json.load(fh)["config"]["robot"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return False
    return isinstance(robot, str) and (robot.lower().endswith((".urdf", ".xml")) or os.sep in robot)


def rebuild_path(run_dir: str, summary: dict, robot, registry):
    """The run's path: the registered path ``summary.json`` names, or its waypoint file (``path_file``)."""
    from topto.app.options import PlanConfig
    from topto.app.wiring import load_path

    where = os.path.join(run_dir, "summary.json")
    name = _field(summary, "path", str, where)
    file = summary.get("path_file")
    if file is not None:
        if not isinstance(file, str):
            raise ConfigError(f"{where} is damaged: 'path_file' is not a file name")
        if not os.path.exists(file):           # a waypoint file, or a program (a folder or a .toml)
            raise ConfigError(f"the run's waypoint file {file} is gone: put it back to export (the run directory "
                              f"keeps the path only at its grid columns, path.csv)")
    return load_path(PlanConfig(path=file or name), robot, registry)


def _check_against_record(trajectory: Trajectory, file: str, period: float, joint_names) -> None:
    """Refuse a rebuilt trajectory that is not the one the run recorded in ``file`` (``trajectory.csv``)."""
    try:
        stored = np.loadtxt(file, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read {file}: {first_line(exc)}; the run directory is damaged") from None
    check_sample_count(trajectory, len(joint_names), period)
    rebuilt = np.column_stack([np.reshape(v, (len(v), -1)) for _, v in trajectory_columns(trajectory.sample(period))])
    if stored.shape != rebuilt.shape or not np.allclose(stored, rebuilt, rtol=_RTOL, atol=_ATOL):
        raise ConfigError(f"the trajectory rebuilt from the run's time law differs from {file}: the robot or the "
                          f"path (a waypoint file edited?) changed since the run; not exported")


def _measurement(folder: str, dof: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Times [s] and torques [N·m] the plant measured on the run of ``folder`` (``run.npz``)."""
    from topto.runs.checkpoint import RUN_FILE

    file = os.path.join(folder, RUN_FILE)
    try:
        with np.load(file, allow_pickle=False) as z:
            t, tau = np.asarray(z["t"], dtype=float), np.asarray(z["tau"], dtype=float)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{file}: cannot read the measurement ({type(exc).__name__}: {first_line(exc)}); "
                          f"the run directory is damaged") from None
    if t.ndim != 1 or tau.shape != (t.size, dof) or np.any(np.diff(t) <= 0):
        raise ConfigError(f"{file}: the measurement is not {dof} torques at increasing times; the run directory "
                          f"is damaged")
    return (t, tau) if t.size else (None, None)


def load_run_trajectory(run_dir: str, run: int | None = None, registry=None) -> RunTrajectory:
    """Run ``run``'s trajectory (None: the final one) rebuilt from ``run_dir``.

    Raises:
        ConfigError: not a run directory, no such run, no final trajectory yet, a damaged file,
            or a path or robot that no longer gives the recorded trajectory.
    """
    from topto.plugins import get_registry
    from topto.runs.checkpoint import LEARNED_FILE, STEP1_FILE, check_run_dir

    summary = read_summary(run_dir)
    check_run_dir(run_dir)            # a run directory from elsewhere: refuse files that could run code
    where = os.path.join(run_dir, "summary.json")
    k, final, folder = select_run(run_dir, summary, run)
    reg = registry or get_registry()
    robot = rebuild_robot(run_dir, summary, reg)
    path = rebuild_path(run_dir, summary, robot, reg)
    period = check_number(summary.get("control_period"), "control_period", 0, lo_open=True, unit="s",
                          where=f"{where}: ")
    velocity, acceleration = _limits(summary, robot.dof, where)
    base = folder if folder is not None else run_dir
    trajectory = time_law(os.path.join(base, LEARNED_FILE if folder is not None else STEP1_FILE), summary, path,
                          where)
    _check_against_record(trajectory, os.path.join(base, "trajectory.csv"), period, robot.joint_names)
    t, tau = _measurement(folder, robot.dof) if folder is not None else (None, None)
    return RunTrajectory(run_dir, k, final, trajectory, tuple(robot.joint_names), period, velocity, acceleration,
                         t, tau, _jerk_limit(summary, robot.dof, where))


# Sampling and checking -----------------------------------------------------------------------

def export_sample(rt: RunTrajectory, dt: float | None = None) -> tuple[TrajectorySample, float]:
    """The trajectory at ``t = 0, dt, 2 dt, …`` up to the first sample at or after T (then at rest at
    the end), as :meth:`Trajectory.sample` gives it; ``dt`` [s] defaults to the control period. A
    law that ends moving ends at T exactly, at q(1) in the state it hands over to the next move."""
    dt = rt.control_period if dt is None else dt
    duration = rt.trajectory.duration
    count = duration / dt + 2
    need = count * len(rt.joint_names) * 8 * 16     # the sample, the text of a point, temporaries
    if count > MAX_SAMPLES or need > available_memory() // 2:
        raise ConfigError(f"{1.0 / dt:g} Hz over the trajectory's {duration:.4g} s is {count:.3g} points "
                          f"(about {need / 2 ** 20:.0f} MiB): too many to export; choose a lower --rate")
    if rt.trajectory.sd[-1] > 0.0:
        return rt.trajectory.at(np.r_[np.arange(int(np.ceil(duration / dt - 1e-9))) * dt, duration]), dt
    return rt.trajectory.sample(dt), dt


def check_limits(sample: TrajectorySample, rt: RunTrajectory, rate: float) -> None:
    """SafetyError (one line: joint, time, ratio) if any sample's |q̇|, |q̈| or jerk is over the run's limit,
    or any value is not finite; ``rate`` [Hz] is named in the message."""
    for what, values in (("position", sample.q), ("velocity", sample.qd), ("acceleration", sample.qdd)):
        bad = ~np.isfinite(values)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise SafetyError(f"not exported: joint {rt.joint_names[j]} {what} is {values[i, j]} at "
                              f"t = {sample.t[i]:.6f} s")
    worst = None
    kinds = [("velocity", sample.qd, rt.velocity, "rad/s"), ("acceleration", sample.qdd, rt.acceleration, "rad/s²")]
    if rt.jerk is not None:        # finite differences of q̈ at the export rate, from rest
        kinds.append(("jerk", jerk_of(sample), rt.jerk, "rad/s³"))
    for what, values, limit, unit in kinds:
        ratio = np.abs(values) / limit
        i, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        if ratio[i, j] > 1.0 and (worst is None or ratio[i, j] > worst[0]):
            worst = (ratio[i, j], what, values[i, j], limit[j], unit, i, j)
    if worst is not None:
        ratio, what, value, limit, unit, i, j = worst
        raise SafetyError(f"not exported: joint {rt.joint_names[j]} {what} {value:.6g} {unit} at "
                          f"t = {sample.t[i]:.6f} s is {ratio:.6g}× its limit {limit:g} {unit} (run {rt.k} "
                          f"at {rate:g} Hz)")


def measured_torque(t_measured: np.ndarray, tau_measured: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Measured torques [N·m] interpolated linearly onto the times ``t`` [s], shape ``(K, dof)``;
    NaN at the times outside the measured span ``[t_measured[0], t_measured[-1]]``."""
    out = np.full((t.size, tau_measured.shape[1]), np.nan)
    covered = (t >= t_measured[0] - _COVER_SLACK) & (t <= t_measured[-1] + _COVER_SLACK)
    if t_measured.size == 1:
        out[covered] = tau_measured[0]
        return out
    for j in range(tau_measured.shape[1]):
        out[covered, j] = np.interp(t[covered], t_measured, tau_measured[:, j])
    return out


# Formats -----------------------------------------------------------------------------------

def table_columns(sample: TrajectorySample, rt: RunTrajectory) -> list[tuple[str, np.ndarray]]:
    """The columns of ``trajectory.csv`` (:func:`~topto.runs.layout.trajectory_columns`) and, when the
    run was measured, ``tau`` (:func:`measured_torque`); 2-D blocks expand to ``<name>_<joint>``."""
    columns = trajectory_columns(sample)
    if rt.measured_t is not None and rt.measured_tau is not None:
        columns.append(("tau", measured_torque(rt.measured_t, rt.measured_tau, sample.t)))
    return columns


def _named(columns: list[tuple[str, np.ndarray]], joint_names) -> list[tuple[str, np.ndarray]]:
    """One ``(name, 1-D array)`` per column, named as :func:`~topto.core.files.csv_text` names them."""
    out = []
    for name, values in columns:
        values = np.asarray(values, dtype=float)
        if values.ndim == 1:
            out.append((name, values))
        else:
            out.extend((f"{name}_{joint}", np.ascontiguousarray(values[:, j])) for j, joint in enumerate(joint_names))
    return out


def npz_bytes(columns: list[tuple[str, np.ndarray]], joint_names) -> bytes:
    """An ``.npz`` with one float array per column (loads with ``allow_pickle=False``)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **dict(_named(columns, joint_names)))
    return buf.getvalue()


def time_from_start(t: np.ndarray) -> list[dict]:
    """``{sec, nanosec}`` of each time ``t`` [s], rounded to whole nanoseconds (nanosec in [0, 10⁹))."""
    ns = np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
    return [{"sec": int(v // 1_000_000_000), "nanosec": int(v % 1_000_000_000)} for v in ns]


def ros2_message(sample: TrajectorySample, joint_names) -> dict:
    """A ``trajectory_msgs/msg/JointTrajectory`` as a dict with the message's field names:
    positions [rad], velocities [rad/s], accelerations [rad/s²], no efforts."""
    stamps = time_from_start(sample.t)
    points = [{"positions": q, "velocities": qd, "accelerations": qdd, "effort": [], "time_from_start": stamp}
              for q, qd, qdd, stamp in zip(sample.q.tolist(), sample.qd.tolist(), sample.qdd.tolist(), stamps,
                                                   strict=True)]
    return {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
            "joint_names": list(joint_names), "points": points}


def ros2_json(message: dict) -> str:
    """The message as JSON: one point per line (floats as Python's ``repr``, exact)."""
    head = {k: v for k, v in message.items() if k != "points"}
    lines = ["{" + json.dumps(head, allow_nan=False)[1:-1] + ', "points": [']
    points = message["points"]
    for i, point in enumerate(points):
        lines.append("  " + json.dumps(point, allow_nan=False) + ("," if i < len(points) - 1 else ""))
    lines.append("]}")
    return "\n".join(lines) + "\n"


def _yaml_float(x: float) -> str:
    """A float as YAML 1.1 and 1.2 read it back exactly: ``repr`` with a ``.`` in the mantissa
    (``1e-05`` would be a string to YAML 1.1 readers, PyYAML's among them)."""
    if not math.isfinite(x):
        raise ValueError(f"{x} has no plain YAML form")
    mantissa, e, exponent = repr(float(x)).partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    return mantissa + (f"e{exponent}" if e else "")


def _yaml_text(text: str) -> str:
    """A string as a YAML double-quoted scalar (JSON's escapes are YAML's)."""
    return json.dumps(text)


def ros2_yaml(message: dict) -> str:
    """The message as YAML in block style, as ``ros2 topic echo`` prints it (strings double-quoted,
    floats exact), readable by any YAML reader (``yaml.safe_load``) and ``ros2 topic pub``."""
    stamp = message["header"]["stamp"]
    lines = ["# trajectory_msgs/msg/JointTrajectory (topto export)",
             "header:", "  stamp:", f"    sec: {int(stamp['sec'])}", f"    nanosec: {int(stamp['nanosec'])}",
             f"  frame_id: {_yaml_text(message['header']['frame_id'])}", "joint_names:"]
    lines += [f"- {_yaml_text(name)}" for name in message["joint_names"]]
    lines.append("points:" if message["points"] else "points: []")
    for point in message["points"]:
        first = True
        for key in ("positions", "velocities", "accelerations", "effort"):
            lead = "- " if first else "  "
            first = False
            values = point[key]
            if not values:
                lines.append(f"{lead}{key}: []")
                continue
            lines.append(f"{lead}{key}:")
            lines += [f"  - {_yaml_float(v)}" for v in values]
        stamp = point["time_from_start"]
        lines += ["  time_from_start:", f"    sec: {int(stamp['sec'])}", f"    nanosec: {int(stamp['nanosec'])}"]
    return "\n".join(lines) + "\n"


def render(fmt: str, sample: TrajectorySample, rt: RunTrajectory) -> bytes:
    """The bytes of the file of format ``fmt``."""
    if fmt in ("ros2-yaml", "ros2-json"):
        message = ros2_message(sample, rt.joint_names)
        return (ros2_yaml(message) if fmt == "ros2-yaml" else ros2_json(message)).encode("utf-8")
    columns = table_columns(sample, rt)
    if fmt == "csv":
        return csv_text(columns, rt.joint_names, fmt="%.17g").encode("utf-8")   # every bit of each float
    if fmt == "npz":
        return npz_bytes(columns, rt.joint_names)
    raise ToptoError(f"unknown export format {fmt!r}")       # check_format ran first
