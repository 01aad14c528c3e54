"""``can-servo``: CiA 402 servo drives on a CAN bus (python-can), one node per joint.

The plant is the CANopen master. On opening it configures each drive by SDO —
modes of operation 8 (cyclic synchronous position), interpolation time period
(0x60C2) and communication cycle (0x1006) = the bus cycle, RPDO1 = controlword +
target position, TPDO1 = statusword + position actual + torque actual, both
synchronous — reads the rated torque (0x6076) and starts the nodes (NMT). For each
run it takes the drives to Operation Enabled (controlword by SDO), moves the arm
gently to the path's start and holds it, then streams the trajectory: every cycle
one RPDO per drive and a SYNC; every drive answers with its TPDO, the measurement
of that SYNC instant. The drives interpolate between setpoints (two cycles of
delay with the simulator's cubic), so each setpoint is sent two cycles ahead.
After the run the drives are switched back to Switched On (holding).

The bus has a bandwidth: a cycle carries a SYNC, n RPDOs (6 bytes) and n TPDOs
(8 bytes), whose worst-case length with bit stuffing is computed from the
bitrate (:func:`topto.plants.can.cia402.bus_load`). The plant refuses a cycle the bus cannot
carry under ``max_bus_load``, saying what would fit, and by default takes the
shortest multiple of the control period that fits (2 ms for six axes at
1 Mbit/s). Measurements come at that cycle.

On python-can's ``virtual`` interface (the default) there are no real drives:
the plant starts the drive simulator (:mod:`topto.servo_sim`) in-process on the
same bus, backed by ``simulate`` (a simulated plant with the mismatch profile),
and runs the cycle in lock-step (the next SYNC once every TPDO is in).
On a real bus (``socketcan``, ``socketcand``, …) SYNC runs in real time.

Faults become :class:`~topto.core.errors.DriveFault` naming the node, the joint and the
cause — an EMCY (over-torque trip 0x8311, SYNC lost 0x8700, …), a statusword in
Fault, no TPDO within the timeout, a node that does not reach Operation Enabled
— and carry the samples measured before it.
"""

from __future__ import annotations

import logging
import math
import struct
import time
import uuid

import numpy as np

from topto.core.checks import check_number, is_number
from topto.core.errors import ConfigError, DriveFault, PlantError
from topto.core.measurement import Measurement
from topto.core.trajectory import Trajectory
from topto.plants.base import Plant, check_period_and_seed
from topto.plants.can import cia402 as C

__all__ = ["CanServoPlant"]

#: What this plant's one-line messages start with.
_WHERE = "can-servo plant: "
#: Setpoints sent ahead of the SYNC they are for (the drives' interpolation delay).
LEAD = 2
#: Speed of the move to the path's start, as a fraction of the velocity limits.
APPROACH_SPEED = 0.2


class CanServoPlant(Plant):
    """CiA 402 drives in cyclic synchronous position mode over a python-can bus.

    Args:
        robot: The robot (joint order of ``node_ids``).
        control_period: The base period [s]; the bus cycle is a multiple of it.
        seed: Seed of the simulator's sensor noise (virtual bus).
        mismatch, torque_limit, velocity_limit: The simulator's profile and the limits
            it refers to; ``velocity_limit`` also bounds the move to the start.
        interface, channel, bitrate: The python-can bus (``virtual``, ``socketcan``
            ``can0``, ``socketcand`` …) and its bitrate [bit/s] (for the bus load).
        host, port: For ``socketcand``: the daemon's address (loopback only here).
        node_ids: CANopen node id of each joint's drive (default 1…dof).
        cycle_s: Bus cycle [s] (default: the shortest multiple of the control period that fits).
        max_bus_load: Largest accepted bus load [-] (0.8).
        gear_ratio: Motor turns per joint turn, per joint or one for all (100).
        counts_per_rev: Encoder counts per motor turn (2^20).
        simulate: Plant backing the in-process drive simulator (``mujoco``, ``pybullet``,
            ``pinocchio``; default ``mujoco`` on the virtual bus, none elsewhere).
        trip: The drives' max torque (0x6072) as a multiple of the torque limit: the
            hard torque ceiling they trip at (default 2).
        on_trip: ``stop`` (default) ends the loop on an over-torque trip; ``mark``
            marks the states the trip reached and goes on.
        settle_s: Hold at the path's start before a run [s].
        tpdo_timeout_s: Longest wait for the TPDOs of a SYNC [s] (default 50 ms on a real
            bus, 1 s against a simulator, whose clock is simulated).
        enable_timeout_s: Longest wait for Operation Enabled [s].
        sim_faults: Faults the simulator injects (``KIND:node=N,after=K``; see
            :class:`topto.plants.can.drives.Fault`), for tests.
    """

    name = "can-servo"

    takes_mismatch = True

    @classmethod
    def from_context(cls, context, **options):
        """The drives' max torque (0x6072) is the plan's torque trip; its policy, ``--on-trip``."""
        return super().from_context(context, trip=context.torque_trip, on_trip=context.on_trip, **options)

    def __init__(self, robot, *, control_period: float = 1e-3, seed: int = 0, mismatch="default",
                 torque_limit=None, velocity_limit=None, interface: str = "virtual", channel=None,
                 bitrate: int = 1_000_000, host: str = "127.0.0.1", port: int = 29536, node_ids=None,
                 cycle_s: float | None = None, max_bus_load: float = 0.8, gear_ratio=100.0,
                 counts_per_rev: int = 1 << 20, simulate: str | None = None, trip: float = 2.0,
                 on_trip: str = "stop", settle_s: float = 0.2, tpdo_timeout_s: float | None = None,
                 enable_timeout_s: float = 1.0, pace: str | None = None, reset_faults: bool = False,
                 sim_faults=()):
        import can

        self._can = can
        base, self.seed = check_period_and_seed(self.name, control_period, seed)
        self.robot = robot
        dof = robot.dof
        self.torque_limit = np.asarray(robot.effort if torque_limit is None else torque_limit, dtype=float)
        self.velocity_limit = np.asarray(robot.velocity if velocity_limit is None else velocity_limit, dtype=float)
        self.node_ids = parse_node_ids(node_ids, dof)
        self.gear_ratio = _per_joint(gear_ratio, dof, "gear_ratio")
        self.counts_per_rev = check_number(counts_per_rev, "counts_per_rev", 1, integer=True, where=_WHERE)
        if simulate is not None and interface != "virtual":
            raise ConfigError(f"can-servo plant: simulate runs drives on the virtual bus only, not on "
                              f"{interface} (start topto servo-sim for simulated drives elsewhere)")
        if pace not in (None, "realtime", "lockstep"):
            raise ConfigError(f"can-servo plant: pace must be realtime or lockstep, got {pace!r}")
        # Lock-step (the next SYNC once every TPDO is in) only against simulated drives, whose
        # clock is the SYNC count; real drives get SYNC in real time, one per cycle.
        self.lockstep = (pace or ("lockstep" if interface == "virtual" else "realtime")) == "lockstep"
        if tpdo_timeout_s is None:       # a simulator's time is simulated: a busy host is no fault
            tpdo_timeout_s = 1.0 if self.lockstep else 0.05
        if not isinstance(reset_faults, bool):
            raise ConfigError(f"can-servo plant: reset_faults must be true or false, got {reset_faults!r}")
        self.reset_faults = reset_faults
        for key, value, low, high in (("max_bus_load", max_bus_load, 0.01, 1.0), ("trip", trip, 1.0, 100.0),
                                      ("settle_s", settle_s, 0.0, 10.0), ("tpdo_timeout_s", tpdo_timeout_s, 1e-4, 10.0),
                                      ("enable_timeout_s", enable_timeout_s, 1e-3, 60.0)):
            check_number(value, key, low, high, where=_WHERE)
        if on_trip not in ("stop", "mark"):
            raise ConfigError(f"can-servo plant: on_trip must be stop or mark, got {on_trip!r}")
        check_number(bitrate, "bitrate", 10_000, 1_000_000, integer=True, unit="bit/s (classical CAN)", where=_WHERE)
        self.bitrate, self.max_bus_load, self.trip, self.on_trip = bitrate, float(max_bus_load), float(trip), on_trip
        self.settle_s, self.tpdo_timeout_s, self.enable_timeout_s = (float(settle_s), float(tpdo_timeout_s),
                                                                      float(enable_timeout_s))
        self.base_period = base
        self.control_period = self._cycle(base, cycle_s)
        self.load = C.bus_load(dof, bitrate, self.control_period)
        self.ceiling = self.trip * self.torque_limit        # the hard torque ceiling [N·m]
        self.late_syncs = 0
        self.interface = interface
        self.simulate = simulate if simulate is not None else ("mujoco" if interface == "virtual" else None)
        if interface == "virtual" and not self.simulate:
            raise ConfigError("can-servo plant: the virtual bus has no drives; give simulate=mujoco|pybullet|pinocchio")
        self._bus = self._sim = None
        self._runs = 0
        self._closed = False
        channel = channel or (f"topto-{uuid.uuid4().hex[:8]}" if interface == "virtual" else
                              "can0" if interface == "socketcand" else None)
        self.channel = channel
        kwargs = {"interface": interface, "channel": channel}
        if interface == "socketcand":
            # python-can's socketcand client opens IPv4 sockets only.
            if host not in ("127.0.0.1", "localhost"):
                raise ConfigError(f"can-servo plant: socketcand host must be loopback (127.0.0.1) here, got {host!r}")
            check_number(port, "port", 1, 65535, integer=True, where=_WHERE)
            kwargs.update(host="127.0.0.1", port=port, tcp_tune=True)
        elif interface not in ("virtual", "socketcan"):     # socketcan's bitrate is set with ip link
            kwargs["bitrate"] = bitrate
        # python-can's socketcand client logs a warning at every connection attempt for 10 s
        # (15 MB on stderr when nothing listens); the one-line error below says it once.
        quiet = logging.getLogger("can.interfaces.socketcand")
        level = quiet.level
        quiet.setLevel(logging.ERROR)
        try:
            self._bus = can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
            raise PlantError(f"can-servo plant: cannot open the {interface} bus {channel!r}: {exc}") from None
        finally:
            quiet.setLevel(level)
        try:
            if self.simulate:
                self._sim = self._start_simulator(mismatch, sim_faults)
            self.scalings = self._configure()
        except BaseException:
            self.close()
            raise

    # Set-up ---------------------------------------------------------------------------
    def _cycle(self, base: float, cycle_s) -> float:
        dof = self.robot.dof
        fits = C.fitting_cycle(dof, self.bitrate, base, self.max_bus_load)
        if cycle_s is None:
            return fits
        check_number(cycle_s, "cycle_s", 1e-4, 0.1, unit="s", where=_WHERE)
        if abs(cycle_s / base - round(cycle_s / base)) > 1e-6:
            raise ConfigError(f"can-servo plant: cycle_s must be a multiple of the control period "
                              f"{base:g} s, got {cycle_s!r}")
        load = C.bus_load(dof, self.bitrate, cycle_s)
        if load.load > self.max_bus_load:
            raise ConfigError(
                f"can-servo plant: {dof} axes at {self.bitrate / 1e6:g} Mbit/s need {load.bits} bits per cycle "
                f"(SYNC + {dof} RPDOs of {C.RPDO.size} B + {dof} TPDOs of {C.TPDO.size} B, worst-case stuffing): "
                f"a {cycle_s * 1e3:g} ms cycle would load the bus {load.load:.0%} (max_bus_load "
                f"{self.max_bus_load:.0%}); a {fits * 1e3:g} ms cycle fits "
                f"({C.bus_load(dof, self.bitrate, fits).load:.0%})")
        return float(cycle_s)

    def _start_simulator(self, mismatch, faults):
        from topto.plants.can.drives import start_drives

        # The backing plant steps its physics as it would run alone (its own period and substeps).
        return start_drives(self.channel, self.robot, self.simulate, mismatch=mismatch,
                            torque_limit=self.torque_limit, velocity_limit=self.velocity_limit,
                            node_ids=self.node_ids, gear_ratio=self.gear_ratio,
                            counts_per_rev=self.counts_per_rev, trip=self.trip, faults=faults,
                            seed=self.seed, control_period=self.base_period)

    def _configure(self) -> list[C.DriveScaling]:
        """SDO set-up of every drive, then NMT start; returns each drive's scaling."""
        cycle_us = int(round(self.control_period * 1e6))
        value, exponent = _interpolation_period(self.control_period)
        scalings = []
        for k, node in enumerate(self.node_ids):
            self._nmt(C.NMT.PRE_OPERATIONAL, node)
            self._sdo_write(node, C.OD.MODES_OF_OPERATION, 0, C.CSP, 1, signed=True)
            shown = self._sdo_read(node, C.OD.MODES_DISPLAY, 0, 1, signed=True)
            if shown != C.CSP:
                raise PlantError(f"can-servo plant: node {node} ({self.robot.joint_names[k]}) shows mode {shown} "
                                 f"(0x6061), not {C.CSP} (cyclic synchronous position)")
            self._sdo_write(node, C.OD.INTERPOLATION_PERIOD, 1, value, 1)
            self._sdo_write(node, C.OD.INTERPOLATION_PERIOD, 2, exponent, 1, signed=True)
            self._sdo_write(node, C.OD.COMM_CYCLE_PERIOD, 0, cycle_us, 4)
            for comm, mapping, layout, cob in ((C.OD.RPDO1_COMM, C.OD.RPDO1_MAPPING, C.RPDO, 0x200),
                                               (C.OD.TPDO1_COMM, C.OD.TPDO1_MAPPING, C.TPDO, 0x180)):
                # CiA 301 remapping: invalidate the PDO (COB-ID bit 31), clear, map, count, validate.
                self._sdo_write(node, comm, 1, C.PDO_INVALID | (cob + node), 4)
                self._sdo_write(node, mapping, 0, 0, 1)
                for sub, entry in enumerate(layout.mapping_values(), start=1):
                    self._sdo_write(node, mapping, sub, entry, 4)
                self._sdo_write(node, mapping, 0, len(layout.entries), 1)
                self._sdo_write(node, comm, 2, 1, 1)                     # synchronous, every SYNC
                self._sdo_write(node, comm, 1, cob + node, 4)
            rated = self._sdo_read(node, C.OD.RATED_TORQUE, 0, 4) / 1000.0     # mN·m → N·m
            if rated <= 0:
                raise PlantError(f"can-servo plant: node {node} ({self.robot.joint_names[k]}) reports a rated "
                                 f"torque of 0 (0x6076): configure the drive")
            scaling = C.DriveScaling(float(self.gear_ratio[k]), self.counts_per_rev, rated)
            # 0x6072 clamps (or trips) the drive's torque: lower it to the ceiling, never raise it.
            configured = self._sdo_read(node, C.OD.MAX_TORQUE, 0, 2)
            ceiling = min(configured, 32767, int(round(self.ceiling[k] / scaling.torque_step)))
            if ceiling != configured:
                self._sdo_write(node, C.OD.MAX_TORQUE, 0, ceiling, 2)
            scalings.append(scaling)
        for node in self.node_ids:
            self._nmt(C.NMT.START, node)
        return scalings

    # Bus primitives ---------------------------------------------------------------------
    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self._bus.send(self._can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except (self._can.CanError, OSError) as exc:
            raise PlantError(f"can-servo plant: sending 0x{cob_id:03X} failed: {exc}") from None

    def _nmt(self, command: int, node: int) -> None:
        self._send(0x000, bytes([command, node]))

    def _joint(self, node: int) -> str:
        return self.robot.joint_names[self.node_ids.index(node)]

    def _drain(self) -> list:
        """Take every frame already received (late replies, an earlier run's TPDOs); return EMCYs."""
        emcy = []
        while (msg := self._bus.recv(timeout=0.0)) is not None:
            if self._ours(msg) and 0x081 <= msg.arbitration_id <= 0x0FF:
                emcy.append(msg)
        return emcy

    @staticmethod
    def _ours(msg) -> bool:
        """A data frame with an 11-bit identifier (nothing else is CANopen's)."""
        return not (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame)

    def _sdo(self, node: int, request: bytes, what: str, timeout: float = 0.5):
        """One expedited SDO transfer; only the reply to this very request is taken."""
        self._drain()
        self._send(0x600 + node, request)
        want_upload, index_sub = request[0] == 0x40, request[1:4]
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            msg = self._bus.recv(timeout=max(left, 0.0)) if left > 0 else None
            if msg is None:
                raise PlantError(f"can-servo plant: node {node} ({self._joint(node)}) did not answer the SDO "
                                 f"{what} within {timeout:g} s: is the drive powered, its node id and bitrate right?")
            if msg.arbitration_id != 0x580 + node or not self._ours(msg) or len(msg.data) != 8 \
                    or bytes(msg.data[1:4]) != index_sub:
                continue
            try:
                kind, index, sub, payload = C.parse_sdo_response(msg.data)
            except ValueError:
                continue
            if kind == "abort":
                raise PlantError(f"can-servo plant: node {node} ({self._joint(node)}) refused {what}: "
                                 f"SDO abort 0x{payload:08X}")
            if (kind == "upload") == want_upload:
                return payload

    def _sdo_write(self, node, index, sub, value, size, signed=False) -> None:
        data = int(value).to_bytes(size, "little", signed=signed)
        self._sdo(node, C.sdo_download_request(index, sub, data), f"write 0x{index:04X}:{sub}")

    def _sdo_read(self, node, index, sub, size, signed=False) -> int:
        payload = self._sdo(node, C.sdo_upload_request(index, sub), f"read 0x{index:04X}:{sub}")
        return int.from_bytes(bytes(payload)[:size], "little", signed=signed)

    # Execution ------------------------------------------------------------------------
    def execute(self, trajectory: Trajectory) -> Measurement:
        if self._closed:
            raise ConfigError("can-servo plant is closed")
        if trajectory.path.dof != self.robot.dof:
            raise ConfigError(f"trajectory has {trajectory.path.dof} joints, the robot {self.robot.dof}")
        self._runs += 1
        period = self.control_period
        start = trajectory.path.q(0.0)[0]
        steps = int(math.ceil(trajectory.duration / period - 1e-9))
        times = np.arange(steps + LEAD + 1) * period
        run = trajectory.at(np.minimum(times, trajectory.duration)).q
        self._check_counts(run)
        self._drain()
        try:
            actual = self._enable()
        except BaseException:
            self._stop_drives()                 # the drives already enabled must not stay so
            raise
        t, q, tau = [], [], []
        cycle, first = 0, 0
        try:
            approach = _approach(actual, start, APPROACH_SPEED * self.velocity_limit, period)
            hold = np.repeat(start[None, :], int(round(self.settle_s / period)) + LEAD + 1, axis=0)
            stream = np.vstack([approach, hold, run])
            self._check_counts(stream)
            first = approach.shape[0] + hold.shape[0]          # cycle of the run's first sample
            self.late_syncs = 0
            for cycle in range(first + steps + 1):
                target = stream[min(cycle + LEAD, stream.shape[0] - 1)]
                answers = self._cycle_once(target, cycle - first, trajectory)
                if cycle >= first:
                    t.append((cycle - first) * period)
                    q.append(answers[0])
                    tau.append(answers[1])
            # An EMCY right after the last SYNC still belongs to this run.
            time.sleep(min(period, 0.01))
            for msg in self._drain():
                self._raise_emcy(msg, f"t = {t[-1]:.4g} s (after the last SYNC)")
        except DriveFault as fault:
            sample = getattr(fault, "sample", None)
            if sample is not None and cycle >= first:     # the samples of the SYNC the fault came at
                t.append((cycle - first) * period)
                q.append(sample[0])
                tau.append(sample[1])
            fault.measurement = self._measurement(t, q, tau, partial=True, error=str(fault)) if t else None
            self._stop_drives()
            raise
        except BaseException:
            self._stop_drives()
            raise
        self._disable()
        return self._measurement(t, q, tau)

    def _check_counts(self, setpoints) -> None:
        """Every setpoint fits 0x607A (int32 counts), or the joint is named before anything moves."""
        limit = 2 ** 31 - 1
        for j, scaling in enumerate(self.scalings):
            worst = float(np.max(np.abs(setpoints[:, j]))) if setpoints.size else 0.0
            if abs(scaling.counts(worst)) > limit:
                raise ConfigError(f"can-servo plant: {self.robot.joint_names[j]} at {worst:.4g} rad is "
                                  f"{scaling.counts(worst)} counts, beyond 0x607A's int32: lower gear_ratio "
                                  f"or counts_per_rev")

    def _stop_drives(self) -> None:
        """After an error: quick stop, then Switched On, every drive, whatever answers."""
        for word in (C.QUICK_STOP, C.SWITCH_ON):
            for node in self.node_ids:
                try:
                    self._sdo_write(node, C.OD.CONTROLWORD, 0, word, 2)
                except PlantError:
                    pass

    def _cycle_once(self, target, k: int, trajectory):
        """One bus cycle: RPDOs, SYNC, every TPDO; returns measured ``(q, tau)``."""
        period = self.control_period
        if not self.lockstep:
            now = time.perf_counter()
            wait = self._next_sync - now
            if wait > 0:
                time.sleep(wait)
            elif wait < -0.5 * period:
                # Late by more than half a cycle: no burst of SYNCs to catch up (the drives
                # interpolate one setpoint per SYNC); start the schedule again from now.
                self.late_syncs += 1
                self._next_sync = now
            self._next_sync += period
        for j, node in enumerate(self.node_ids):
            counts = self.scalings[j].counts(float(target[j]))
            self._send(0x200 + node, C.RPDO.pack(C.ENABLE_OPERATION, counts))
        self._send(0x080, b"")
        q, tau = np.empty(len(self.node_ids)), np.empty(len(self.node_ids))
        missing = set(self.node_ids)
        deadline = time.monotonic() + self.tpdo_timeout_s
        when = f"t = {k * period:.4g} s" if k >= 0 else "the move to the start"
        fault = None
        while missing:
            left = deadline - time.monotonic()
            msg = self._bus.recv(timeout=left) if left > 0 else None
            if msg is None:
                if fault is not None:            # a faulted drive may send no TPDO: the EMCY says why
                    raise fault
                node = min(missing)
                raise DriveFault(f"can-servo plant: node {node} ({self._joint(node)}): no TPDO within "
                                 f"{self.tpdo_timeout_s * 1e3:g} ms of the SYNC at {when}", node=node,
                                 kind="tpdo-timeout")
            cob = msg.arbitration_id
            if not self._ours(msg):
                continue
            if 0x081 <= cob <= 0x0FF and cob - 0x80 in self.node_ids:
                # Read this SYNC's TPDOs first: the sample at the fault is the evidence.
                fault = fault or self._emcy_fault(msg, when)
            elif 0x181 <= cob <= 0x1FF and cob - 0x180 in missing and len(msg.data) == C.TPDO.size:
                node = cob - 0x180
                j = self.node_ids.index(node)
                status, position, torque = C.TPDO.unpack(msg.data)
                state = C.statusword_state(status)
                q[j] = self.scalings[j].radians(position)
                tau[j] = self.scalings[j].newton_metres(torque)
                missing.discard(node)
                if state != "operation enabled" and fault is None:
                    fault = DriveFault(f"can-servo plant: node {node} ({self._joint(node)}) left Operation "
                                       f"Enabled ({state}) at {when}", node=node, kind="fault")
        if fault is None:
            over = np.abs(tau) > self.ceiling
            if np.any(over):                   # the hard torque ceiling, enforced by the master
                j = int(np.argmax(np.abs(tau) / self.ceiling))
                node = self.node_ids[j]
                fault = DriveFault(f"can-servo plant: node {node} ({self._joint(node)}): torque {tau[j]:.4g} N·m "
                                   f"over the ceiling {self.ceiling[j]:.4g} N·m (trip × limit) at {when}",
                                   node=node, kind="over-torque")
        if fault is not None:
            fault.sample = (q, tau) if k >= 0 else None
            raise fault
        return q, tau

    def _emcy_fault(self, msg, when: str):
        """The DriveFault an EMCY frame reports (None for an error reset, code 0)."""
        node = msg.arbitration_id - 0x80
        code = struct.unpack_from("<H", bytes(msg.data).ljust(2, b"\0"))[0]
        if not code:
            return None
        return DriveFault(f"can-servo plant: node {node} ({self._joint(node)}): EMCY 0x{code:04X} "
                          f"{C.EMCY_CODES.get(code, '')} at {when}".replace("  ", " "), node=node,
                          kind="over-torque" if code == 0x8311 else "emcy", code=code)

    def _raise_emcy(self, msg, when: str) -> None:
        fault = self._emcy_fault(msg, when) if msg.arbitration_id - 0x80 in self.node_ids else None
        if fault is not None:
            raise fault

    def _enable(self) -> np.ndarray:
        """Every drive to Operation Enabled, its target at its position; returns the positions [rad]."""
        actual = np.empty(len(self.node_ids))
        for j, node in enumerate(self.node_ids):
            counts = self._sdo_read(node, C.OD.POSITION_ACTUAL, 0, 4, signed=True)
            actual[j] = self.scalings[j].radians(counts)
            self._sdo_write(node, C.OD.TARGET_POSITION, 0, counts, 4, signed=True)
            deadline = time.monotonic() + self.enable_timeout_s
            while True:
                state = C.statusword_state(self._sdo_read(node, C.OD.STATUSWORD, 0, 2))
                if state == "operation enabled":
                    break
                if time.monotonic() > deadline:
                    raise DriveFault(f"can-servo plant: node {node} ({self._joint(node)}) did not reach Operation "
                                     f"Enabled within {self.enable_timeout_s:g} s (it is in {state})",
                                     node=node, kind="no-enable")
                word = C.controlword_for(state)
                if state == "fault":
                    code = self._sdo_read(node, C.OD.ERROR_CODE, 0, 2)
                    if not (self.reset_faults or (self.on_trip == "mark" and code == 0x8311)):
                        raise DriveFault(f"can-servo plant: node {node} ({self._joint(node)}) is in fault 0x{code:04X} "
                                         f"{C.EMCY_CODES.get(code, '')}: clear it at the drive, or reset it with "
                                         f"--plant-opt reset_faults=true".replace("  ", " "),
                                         node=node, kind="fault", code=code)
                    self._sdo_write(node, C.OD.CONTROLWORD, 0, 0, 2)    # a fault reset is a rising edge of bit 7
                if word is not None:
                    self._sdo_write(node, C.OD.CONTROLWORD, 0, word, 2)
                time.sleep(0.001)
        self._next_sync = time.perf_counter()
        return actual

    def _disable(self, quiet: bool = False) -> None:
        """Back to Switched On: no torque, the brakes hold the arm; no SYNC is needed."""
        for node in self.node_ids:
            try:
                self._sdo_write(node, C.OD.CONTROLWORD, 0, C.SWITCH_ON, 2)
            except PlantError:
                if not quiet:
                    raise

    def _measurement(self, t, q, tau, partial: bool = False, error: str | None = None) -> Measurement:
        info = {"plant": self.name, "cycle_s": self.control_period, "bus_load": self.load.load,
                "partial": partial, "late_syncs": self.late_syncs}
        if error:
            info["error"] = error
        return Measurement(t=np.array(t), q=np.array(q), tau=np.array(tau), info=info)

    # Plant --------------------------------------------------------------------------------
    def true_dynamics(self) -> dict | None:
        """The simulated arm's own dynamics (for the oracle); None for real drives."""
        return self._sim.plant.true_dynamics() if self._sim is not None else None

    @property
    def max_sample_gap(self) -> float:
        return 1.5 * self.control_period

    def describe(self) -> dict:
        info = {"name": self.name, "control_period": self.control_period, "interface": self.interface,
                "channel": self.channel, "bitrate": self.bitrate, "node_ids": self.node_ids,
                "bus_bits_per_cycle": self.load.bits, "bus_load": self.load.load,
                "max_bus_load": self.max_bus_load, "gear_ratio": self.gear_ratio.tolist(),
                "counts_per_rev": self.counts_per_rev, "lead_cycles": LEAD, "trip": self.trip,
                "on_trip": self.on_trip, "lockstep": self.lockstep, "simulate": self.simulate,
                "reset_faults": self.reset_faults, "torque_ceiling": self.ceiling.tolist()}
        if self._sim is not None:
            info["simulator"] = self._sim.plant.describe()
        return info

    def continue_after(self, runs: int) -> None:
        """The in-process simulator draws each run's sensor noise from (seed, run number);
        a real bus has nothing to continue."""
        if self._sim is not None:
            self._sim.runs_before = int(runs)

    def close(self) -> None:
        self._closed = True
        if self._sim is not None:
            self._sim.stop()
            self._sim = None
        if self._bus is not None:
            try:
                for node in self.node_ids:
                    self._nmt(C.NMT.PRE_OPERATIONAL, node)
            except PlantError:
                pass
            finally:
                self._bus.shutdown()
                self._bus = None


def parse_node_ids(node_ids, dof: int) -> list[int]:
    if node_ids is None:
        return list(range(1, dof + 1))
    if isinstance(node_ids, str):
        try:
            node_ids = [int(v) for v in node_ids.replace(";", ",").split(",")]
        except ValueError:
            raise ConfigError(f"can-servo plant: node_ids must be integers, got {node_ids!r}") from None
    ids = list(node_ids) if isinstance(node_ids, (list, tuple)) else None
    if ids is None or len(ids) != dof or len(set(ids)) != dof or \
            not all(is_number(n, integer=True) and 1 <= n <= 127 for n in ids):
        raise ConfigError(f"can-servo plant: node_ids needs {dof} distinct integers in 1…127, got {node_ids!r}")
    return ids


def _per_joint(value, dof: int, what: str) -> np.ndarray:
    values = np.atleast_1d(np.asarray(value, dtype=float)) if not isinstance(value, str) else None
    if values is None or values.size not in (1, dof) or not np.all(np.isfinite(values)) or np.any(values <= 0):
        raise ConfigError(f"can-servo plant: {what} must be one positive number or {dof}, got {value!r}")
    return np.broadcast_to(values, (dof,)).astype(float)


def _interpolation_period(period: float) -> tuple[int, int]:
    """0x60C2 as (value u8, exponent i8): the period in the coarsest unit that is exact."""
    for exponent in (-3, -4, -5, -6):
        value = period / 10.0 ** exponent
        if abs(value - round(value)) < 1e-6 and round(value) <= 255:
            return int(round(value)), exponent
    raise ConfigError(f"can-servo plant: a cycle of {period:g} s cannot be written to 0x60C2")


def _approach(start, goal, speed, period: float) -> np.ndarray:
    """Setpoints of a gentle quintic move from ``start`` to ``goal`` [rad] (none if already there)."""
    delta = goal - start
    if np.max(np.abs(delta)) < 1e-6:
        return np.empty((0, start.size))
    duration = max(float(np.max(1.875 * np.abs(delta) / speed)), 0.5)
    u = np.arange(1, int(math.ceil(duration / period)) + 1) * period / duration
    u = np.minimum(u, 1.0)[:, None]
    return start + delta * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
