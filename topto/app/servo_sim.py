"""``topto servo-sim``: simulated CiA 402 drives served over socketcand on 127.0.0.1."""

from __future__ import annotations

import time
import uuid
from typing import List, Optional

import typer

__all__ = ["register"]


def register(cli) -> None:
    """Add ``topto servo-sim`` to the command line."""
    from topto.app.cli import parse_floats, reports_errors

    @cli.command("servo-sim")
    @reports_errors
    def servo_sim(
        robot: str = typer.Option("topto6", help="Robot of the simulated arm."),
        plant: str = typer.Option("mujoco", help="Simulated plant behind the drives (mujoco, pybullet, pinocchio)."),
        mismatch: str = typer.Option("default", help="Its mismatch profile (name or TOML file)."),
        host: str = typer.Option("127.0.0.1", help="Loopback address to serve on (127.0.0.1 or ::1)."),
        port: int = typer.Option(29536, help="TCP port (0: any free port, printed)."),
        node_ids: Optional[str] = typer.Option(None, help="Node id of each joint's drive (default 1…dof)."),
        gear_ratio: float = typer.Option(100.0, help="Motor turns per joint turn."),
        counts_per_rev: int = typer.Option(1 << 20, help="Encoder counts per motor turn."),
        torque_limit: Optional[str] = typer.Option(None, help="Joint torque limits [N·m] (default: the robot's)."),
        trip: float = typer.Option(
            2.0, help="Default max torque (0x6072) as a multiple of the limit (the master may set it)."),
        fault: List[str] = typer.Option(
            [], "--fault", help="Inject a fault: KIND:node=N[,after=K] (no-enable, tpdo-stop, sync-loss)."),
        seed: int = typer.Option(0, help="Seed of the torque sensor's noise."),
        duration: Optional[float] = typer.Option(None, help="Stop after this many seconds (default: until Ctrl-C)."),
    ):
        """Simulated CiA 402 drives of a simulated arm, reachable with python-can's socketcand interface
        (interface=socketcand, host=127.0.0.1, port=PORT, channel=can0)."""
        from topto.core.errors import ConfigError
        from topto.plants.can.drives import start_drives
        from topto.plants.can.plant import parse_node_ids
        from topto.plants.can.socketcand import LOOPBACK, SocketcandServer
        from topto.robots.limits import resolve_limits
        from topto.robots.robot import load_robot

        if host not in LOOPBACK:
            raise ConfigError(f"servo-sim serves loopback only (127.0.0.1 or ::1), not {host}")
        if not 0 <= port <= 65535:
            raise ConfigError(f"servo-sim: --port must be a TCP port in [0, 65535], got {port}")
        arm = load_robot(robot)
        limits = resolve_limits(arm, torque=parse_floats(torque_limit, "--torque-limit"))
        ids = parse_node_ids(node_ids, arm.dof)
        channel = f"topto-sim-{uuid.uuid4().hex[:8]}"
        drives = start_drives(channel, arm, plant, mismatch=mismatch, torque_limit=limits["torque"],
                              velocity_limit=limits["velocity"], node_ids=ids, gear_ratio=[gear_ratio] * arm.dof,
                              counts_per_rev=counts_per_rev, trip=trip, faults=fault, seed=seed)
        try:
            server = SocketcandServer(channel, host, port).start()
        except OSError as exc:
            drives.stop()
            raise ConfigError(f"servo-sim: cannot listen on {host}:{port}: {exc.strerror or exc}") from None
        typer.echo(f"topto servo-sim: {arm.dof} drives (nodes {','.join(map(str, ids))}) of {arm.name} on {plant} "
                   f"({mismatch}), socketcand on {server.host}:{server.port}, bus can0", err=False)
        try:
            end = None if duration is None else time.monotonic() + duration
            while end is None or time.monotonic() < end:
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
            drives.stop()
