"""``topto replay-answer DIR``: answer a replay run's pending trajectories with a simulated robot.

A stand-in for the person at the robot, to try the file-exchange flow (and for
topto's CI): for every ``replay/run-<k>/`` without a ``torques.csv`` it rebuilds
the trajectory from ``timelaw.csv`` and the run's path, checks it is the one in
``trajectory.csv``, executes it on a simulated plant (MuJoCo with the ``default``
mismatch unless told otherwise) and writes the log in the documented format.
"""

from __future__ import annotations

import glob
import os

import numpy as np

from topto.core.errors import ConfigError, read_text
from topto.core.files import csv_text, write_csv
from topto.runs.layout import trajectory_columns

from .plant import exchange_folder

__all__ = ["answer_pending"]


def answer_pending(run_dir: str, plant: str = "mujoco", mismatch: str = "default", seed: int = 0) -> list[str]:
    """Write ``torques.csv`` for each pending run of ``run_dir`` from a simulated plant; return them."""
    from topto.app.plan import resume_config
    from topto.app.wiring import load_path
    from topto.core.trajectory import Trajectory
    from topto.plants.context import PlantContext
    from topto.plants.mismatch import load_profile
    from topto.plugins import get_registry
    from topto.robots.limits import resolve_limits
    from topto.robots.robot import load_robot

    if plant == "replay":
        raise ConfigError("replay-answer needs a simulated plant (mujoco, pybullet, pinocchio)")
    config = resume_config(run_dir)
    if config.plant != "replay":
        raise ConfigError(f"{run_dir} is a run on plant '{config.plant}', not on replay: nothing to answer")
    registry = get_registry()
    robot = load_robot(config.robot, registry)
    path = load_path(config, robot, registry)
    limits = resolve_limits(robot, config.velocity, config.acceleration, config.torque)
    written = []
    exchange = exchange_folder(run_dir, config.plant_options.get("exchange_dir"))
    for folder in sorted(glob.glob(os.path.join(exchange, "run-*"))):
        log = os.path.join(folder, "torques.csv")
        if os.path.exists(log):
            continue
        law = np.loadtxt(os.path.join(folder, "timelaw.csv"), delimiter=",", skiprows=1, ndmin=2)
        trajectory = Trajectory(path, law[:, 0], law[:, 1])
        sent = read_text(os.path.join(folder, "trajectory.csv"), "replay trajectory", ConfigError)
        if csv_text(trajectory_columns(trajectory.sample(config.control_period)), robot.joint_names) != sent:
            raise ConfigError(f"{folder}: timelaw.csv does not give trajectory.csv (edited by hand?)")
        k = int(os.path.basename(folder).split("-")[1])
        context = PlantContext(robot, config.control_period, seed, limits["torque"], limits["velocity"],
                               limits["acceleration"], load_profile(mismatch))
        with registry.get("plant", plant).from_context(context) as sim:
            # Run k's noise stream, as the plant run directly draws it for its k-th execution.
            sim.continue_after(k)
            m = sim.execute(trajectory)
        # Every bit: the torque map's closed loop differentiates q twice, and 10 digits moved the
        # loop's choices (which joints it models) and so its runs against the plant run directly.
        write_csv(log, [("t", m.t), ("tau", m.tau), ("q", m.q)], robot.joint_names, fmt="%.17g")
        written.append(log)
    return written


def register(cli) -> None:
    """Add ``topto replay-answer`` to the command line."""
    import typer

    from topto.app.cli import reports_errors

    @cli.command("replay-answer")
    @reports_errors
    def replay_answer(
        run_dir: str = typer.Argument(..., help="Run directory of a `topto plan --plant replay` run."),
        plant: str = typer.Option("mujoco", help="Simulated plant standing in for the robot."),
        mismatch: str = typer.Option("default", help="Its mismatch profile."),
        seed: int = typer.Option(0, help="Seed of its sensor noise (run k draws its k-th stream, as the plant "
                                         "run directly does)."),
    ):
        """Answer the pending replay runs of RUN_DIR with a simulated robot (to try the flow)."""
        written = answer_pending(run_dir, plant, mismatch, seed)
        for log in written:
            typer.echo(f"wrote {log}")
        if not written:
            typer.echo(f"no run of {run_dir} is waiting for a torque log")
