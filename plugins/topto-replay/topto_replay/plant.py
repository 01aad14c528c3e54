"""``replay``: a plant for a real robot without a driver integration, by file exchange.

For each run the plant writes the trajectory to a folder and waits for the
measured-torque log the user records on the robot; it checks the log and hands
it to the interaction loop as the measurement. When the log is not there (after
``wait_s``), the run stops with :class:`~topto.core.errors.MeasurementPending` and
``topto plan --resume DIR`` goes on once the file is written.

Files, in ``<run directory>/replay/run-<k>/`` (k = 000 is step 1's trajectory):

``trajectory.csv`` (written by topto)
    ``t, s, sd, sdd, q_<joint>…, qd_<joint>…, qdd_<joint>…`` at the control period,
    t from 0 at the first setpoint [s, -, 1/s, 1/s², rad, rad/s, rad/s²]. Send q(t)
    (and q̇, q̈ if your controller takes feedforward) to the robot at that period.
``timelaw.csv`` (written by topto)
    ``s, sd``: the time law at the grid columns, the exact trajectory the samples
    come from (with the path, it rebuilds :class:`~topto.core.trajectory.Trajectory`).
``torques.csv`` (written by you)
    The log of that run: a header, then one row per sample, comma-separated:
    ``t`` [s] from the first setpoint, ``tau_<joint>`` [N·m] for every joint (the
    measured joint torque: motor current × torque constant × gear ratio, or a torque
    sensor), optionally ``q_<joint>`` [rad] measured positions. Column order is free;
    other columns are ignored. Samples may come at any rate that leaves no gap
    longer than ``max_gap_s`` (default 5 control periods) and must cover the whole
    trajectory; samples before 0 or after its end are left out. Write the file under
    another name and rename it when complete (a plant that waits reads it once its
    size stops changing).

``--resume`` continues from the last run whose log was read (topto's durable runs;
the plant is told where with :meth:`ReplayPlant.continue_after`). A trajectory is
written again only for a run not yet answered, and topto refuses to go on if it
differs from the one already handed out: the log on disk would then not belong to it.
"""

from __future__ import annotations

import os
import time

import numpy as np

from topto.core.checks import check_number
from topto.core.errors import ConfigError, MeasurementPending, PlantError
from topto.core.files import atomic_write, csv_text, write_csv
from topto.core.measurement import Measurement
from topto.plants.base import Plant, check_period_and_seed
from topto.runs.layout import trajectory_columns

from .log import read_torque_log

__all__ = ["ReplayPlant", "exchange_folder"]


def exchange_folder(run_dir: str | None, exchange_dir: str | None) -> str:
    """The folder of the exchange files: ``exchange_dir`` (absolute, or relative to the run
    directory, so that ``--resume`` from anywhere finds it), else ``run_dir/replay``."""
    if exchange_dir and os.path.isabs(exchange_dir):
        return exchange_dir
    if not run_dir:
        raise ConfigError("replay plant: needs a run directory (topto plan sets it) or an absolute exchange_dir")
    return os.path.abspath(os.path.join(run_dir, exchange_dir or "replay"))


class ReplayPlant(Plant):
    """Trajectories out as files, measured torques in as files.

    Args:
        robot: The robot (joint names and order of every file).
        control_period: Period of the trajectory samples written [s].
        seed: Unused (a real robot has its own noise); kept for the plant contract.
        run_dir: The run directory (set by ``topto plan``); files go to ``run_dir/replay``.
        exchange_dir: Folder to use instead of ``run_dir/replay`` (a shared drive the
            robot's controller sees, say); a relative one is relative to the run directory.
        wait_s: How long to wait for each log before stopping (MeasurementPending) [s]
            (0: stop at once).
        poll_s: How often to look for the log while waiting [s].
        max_gap_s: Longest allowed gap between logged samples [s] (default: 5 periods).
        max_position_error: Largest |q_logged − q_reference| accepted [rad]: above it
            the log is not of this trajectory (or the robot did not follow it).
        torque_limit: Per-joint limits [N·m]; a log with torques over 20× them is
            refused as being in the wrong unit.
    """

    name = "replay"

    @classmethod
    def from_context(cls, context, **options):
        """Trajectories are handed out in the run directory; torques are judged against the plan's limits."""
        return cls(context.robot, control_period=context.control_period, seed=context.seed,
                   run_dir=context.run_dir, torque_limit=context.torque_limit, **options)

    def __init__(self, robot, *, control_period: float = 1e-3, seed: int = 0, run_dir: str | None = None,
                 exchange_dir: str | None = None, wait_s: float = 0.0, poll_s: float = 0.5,
                 max_gap_s: float | None = None, max_position_error: float = 0.05, torque_limit=None):
        self.control_period, self.seed = check_period_and_seed(self.name, control_period, seed)
        folder = exchange_folder(run_dir, exchange_dir)
        for key, value in (("wait_s", wait_s), ("poll_s", poll_s), ("max_position_error", max_position_error),
                           ("max_gap_s", 5 * self.control_period if max_gap_s is None else max_gap_s)):
            check_number(value, key, 0, 1e7, lo_open=key != "wait_s", hi_open=True,
                         unit="rad" if key == "max_position_error" else "s", where="replay plant: ")
        self.robot = robot
        self.folder = os.path.abspath(folder)
        self.wait_s, self.poll_s = float(wait_s), float(poll_s)
        self.max_gap_s = 5 * self.control_period if max_gap_s is None else float(max_gap_s)
        self.max_position_error = float(max_position_error)
        self.torque_limit = None if torque_limit is None else np.asarray(torque_limit, dtype=float)
        self._runs = 0
        self._closed = False

    @property
    def max_sample_gap(self) -> float:
        return self.max_gap_s

    def continue_after(self, runs: int) -> None:
        """A resumed loop's next run is run ``runs`` (its folder ``run-<runs>``)."""
        self._runs = int(runs)

    def run_folder(self, k: int) -> str:
        """Where run ``k``'s files are."""
        return os.path.join(self.folder, f"run-{k:03d}")

    def execute(self, trajectory) -> Measurement:
        if self._closed:
            raise ConfigError("replay plant is closed")
        if trajectory.path.dof != self.robot.dof:
            raise ConfigError(f"trajectory has {trajectory.path.dof} joints, the robot {self.robot.dof}")
        k = self._runs
        folder = self.run_folder(k)
        sent = os.path.join(folder, "trajectory.csv")
        self._hand_out(trajectory, folder, sent)
        log = os.path.join(folder, "torques.csv")
        self._wait_for(log)
        if not os.path.exists(log):
            raise MeasurementPending(f"run the trajectory in {sent} on the robot and write its torque log "
                                     f"to {log}")
        t, tau, q, outside = read_torque_log(log, self.robot.joint_names, trajectory.duration, self.max_gap_s,
                                             self.torque_limit, self.control_period)
        reference = trajectory.at(np.clip(t, 0.0, trajectory.duration)).q
        logged = q is not None
        if logged:
            error = reference - q
            worst = np.unravel_index(np.argmax(np.abs(error)), error.shape)
            if abs(error[worst]) > self.max_position_error:
                raise PlantError(f"{log}: {self.robot.joint_names[worst[1]]} is {error[worst]:+.4g} rad off the "
                                 f"trajectory at t = {t[worst[0]]:.4g} s (max_position_error "
                                 f"{self.max_position_error:g}): is this the log of {sent}?")
        else:
            q, error = reference, np.zeros_like(reference)
        self._runs += 1
        return Measurement(t=t, q=q, tau=tau, info={
            "plant": self.name, "log": log, "positions": "logged" if logged else "reference",
            "samples_outside_trajectory": outside,
            "tracking_error_max": np.max(np.abs(error), axis=0).tolist(),
            "tracking_error_rms": np.sqrt(np.mean(error ** 2, axis=0)).tolist()})

    def _wait_for(self, log: str) -> None:
        """Wait up to ``wait_s`` for ``log``, then until its size holds for one poll
        (a logger may still be writing it; writing elsewhere and renaming is safest)."""
        deadline = time.monotonic() + self.wait_s
        while not os.path.exists(log) and time.monotonic() < deadline:
            time.sleep(min(self.poll_s, max(deadline - time.monotonic(), 0.0)))
        if self.wait_s > 0 and os.path.exists(log):
            size = -1
            while size != os.path.getsize(log):
                size = os.path.getsize(log)
                time.sleep(self.poll_s)

    def _hand_out(self, trajectory, folder: str, sent: str) -> None:
        """Write the run's trajectory files, or check they are the ones already handed out."""
        text = csv_text(trajectory_columns(trajectory.sample(self.control_period)), self.robot.joint_names)
        if os.path.exists(sent):
            with open(sent, encoding="utf-8") as f:
                if f.read() != text:
                    raise PlantError(f"{sent} differs from the trajectory this run would send: the folder "
                                     f"belongs to another configuration or topto version")
            return
        os.makedirs(folder, exist_ok=True)
        write_csv(os.path.join(folder, "timelaw.csv"), [("s", trajectory.s), ("sd", trajectory.sd)],
                  self.robot.joint_names, fmt="%.17g")      # every bit: it rebuilds the trajectory
        atomic_write(sent, text)

    def describe(self) -> dict:
        return {"name": self.name, "control_period": self.control_period, "exchange_dir": self.folder,
                "wait_s": self.wait_s, "max_gap_s": self.max_gap_s,
                "max_position_error": self.max_position_error}

    def close(self) -> None:
        self._closed = True
