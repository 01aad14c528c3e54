"""Simulated CiA 402 drives: one CANopen node per joint of one simulated arm.

Each node has an object dictionary (the entries of :class:`topto.plants.can.cia402.OD`),
answers expedited SDO reads and writes (PDO mappings included), follows NMT and
the CiA 402 power state machine driven by its controlword, and in Operational
takes its controlword and target position from its RPDO and sends its TPDO on
every SYNC (transmission type 1).

The arm behind them is a topto simulated plant (MuJoCo or PyBullet with their
servo, or Pinocchio's exact inverse dynamics: a perfect servo) with a mismatch
profile. On each SYNC, once every drive is in Operation Enabled, the drives take
their new target and the arm moves for one cycle. The drives interpolate their
setpoints with a cubic B-spline over the last four, so the arm follows
the setpoint two SYNCs back: the servo plant sends each setpoint two cycles
ahead. (A uniform cubic B-spline through the last four setpoints: its acceleration
never overshoots the setpoints', as an interpolating cubic's does at every switch of
a time-optimal trajectory.) The servo law is the simulated plants' (feedforward from the nominal model
along the interpolated reference, plus position and velocity feedback), as an
industrial robot's drives run with their controller's feedforward. A TPDO
carries the position (encoder counts) and the motor torque (per-mille of rated
torque, through the profile's sensor) at the SYNC instant.

A drive trips (fault, EMCY 0x8311) when its torque exceeds its max torque
(0x6072). Faults can be injected (:class:`Fault`): a node that never enables, one
that stops sending TPDOs, one that loses SYNC.
"""

from __future__ import annotations

import importlib
import struct
import threading
from dataclasses import dataclass

import can
import numpy as np

from topto.core.checks import check_number
from topto.plants.can import cia402 as C
from topto.plants.servo import ServoPlant
from topto.robots.robot import inverse_dynamics

__all__ = ["DriveSet", "Fault", "parse_fault", "simulated_scalings", "start_drives"]

#: Objects whose values are signed, and their sizes [bits] (for SDO and PDO mapping).
OBJECTS = {
    C.OD.ERROR_REGISTER: (8, False), C.OD.COMM_CYCLE_PERIOD: (32, False), C.OD.ERROR_CODE: (16, False),
    C.OD.CONTROLWORD: (16, False), C.OD.STATUSWORD: (16, False), C.OD.MODES_OF_OPERATION: (8, True),
    C.OD.MODES_DISPLAY: (8, True), C.OD.POSITION_ACTUAL: (32, True), C.OD.MAX_TORQUE: (16, False),
    C.OD.RATED_TORQUE: (32, False), C.OD.TORQUE_ACTUAL: (16, True), C.OD.TARGET_POSITION: (32, True),
}
READ_ONLY = {C.OD.STATUSWORD, C.OD.MODES_DISPLAY, C.OD.POSITION_ACTUAL, C.OD.TORQUE_ACTUAL,
             C.OD.RATED_TORQUE, C.OD.ERROR_CODE, C.OD.ERROR_REGISTER}


@dataclass(frozen=True)
class Fault:
    """A fault to inject on ``node``. Kinds: ``no-enable`` (does not reach Operation Enabled
    once it has been enabled ``after`` times), ``tpdo-stop`` (sends no TPDO after ``after``
    SYNCs of a run), ``sync-loss`` (declares SYNC lost after ``after`` SYNCs of a run:
    EMCY 0x8700, fault), ``disable`` (drops to Switch On Disabled after ``after`` SYNCs,
    with no EMCY, as on a safe-torque-off input)."""

    kind: str
    node: int
    after: int = 0


FAULT_KINDS = ("no-enable", "tpdo-stop", "sync-loss", "disable")


def parse_fault(text: str) -> Fault:
    """``KIND:node=N[,after=K]`` → :class:`Fault` (ValueError naming the problem)."""
    kind, _, rest = text.partition(":")
    if kind not in FAULT_KINDS:
        raise ValueError(f"fault kind must be one of {', '.join(FAULT_KINDS)}, got {kind!r}")
    fields = dict(item.split("=", 1) for item in rest.split(",") if "=" in item)
    try:
        return Fault(kind, int(fields["node"]), int(fields.get("after", 0)))
    except (KeyError, ValueError):
        raise ValueError(f"fault {text!r}: write {kind}:node=N[,after=K]") from None


class _Node:
    """One drive's object dictionary and state."""

    def __init__(self, node_id: int, scaling: C.DriveScaling, max_torque_permille: int):
        self.id = node_id
        self.scaling = scaling
        self.nmt = C.NMT.PRE_OP
        self.state = "switch on disabled"
        self.controlword = 0
        self.od = {(C.OD.MODES_OF_OPERATION, 0): 0, (C.OD.MODES_DISPLAY, 0): 0,
                   (C.OD.RATED_TORQUE, 0): int(round(scaling.rated_torque * 1000)),
                   (C.OD.MAX_TORQUE, 0): max_torque_permille, (C.OD.ERROR_CODE, 0): 0,
                   (C.OD.ERROR_REGISTER, 0): 0, (C.OD.COMM_CYCLE_PERIOD, 0): 0,
                   (C.OD.INTERPOLATION_PERIOD, 1): 1, (C.OD.INTERPOLATION_PERIOD, 2): -3,
                   (C.OD.TARGET_POSITION, 0): 0, (C.OD.POSITION_ACTUAL, 0): 0, (C.OD.TORQUE_ACTUAL, 0): 0,
                   (C.OD.CONTROLWORD, 0): 0,
                   (C.OD.RPDO1_COMM, 1): 0x200 + node_id, (C.OD.RPDO1_COMM, 2): 0xFF,
                   (C.OD.TPDO1_COMM, 1): 0x180 + node_id, (C.OD.TPDO1_COMM, 2): 0xFF}
        for base, layout in ((C.OD.RPDO1_MAPPING, C.RPDO), (C.OD.TPDO1_MAPPING, C.TPDO)):
            values = layout.mapping_values()
            self.od[base, 0] = len(values)
            for k, v in enumerate(values, start=1):
                self.od[base, k] = v

    def statusword(self) -> int:
        bits = {"not ready to switch on": 0x00, "switch on disabled": 0x40, "ready to switch on": 0x21,
                "switched on": 0x23, "operation enabled": 0x27, "quick stop active": 0x07,
                "fault reaction active": 0x0F, "fault": 0x08}[self.state]
        return bits | 0x0200       # bit 9: remote

    def layout(self, base: int) -> C.PdoLayout:
        entries = []
        for k in range(1, self.od[base, 0] + 1):
            value = self.od[base, k]
            index, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
            entries.append((index, sub, bits, OBJECTS.get(index, (bits, False))[1]))
        return C.PdoLayout(tuple(entries))

    def apply_controlword(self, word: int, refuse_enable: bool) -> None:
        """The state machine's transitions on a new controlword (CiA 402 Fig. 6)."""
        previous, self.controlword = self.controlword, word
        if self.state == "fault":
            if word & 0x80 and not previous & 0x80:          # rising edge of fault reset
                self.state = "switch on disabled"
                self.od[C.OD.ERROR_CODE, 0] = 0
            return
        command = word & 0x8F
        if command & 0x02 == 0:                               # disable voltage
            self.state = "switch on disabled"
        elif command & 0x04 == 0:                             # quick stop
            self.state = "switch on disabled" if self.state != "operation enabled" else "quick stop active"
        elif command & 0x0F == 0x06:                          # shutdown
            self.state = "ready to switch on"
        elif command & 0x0F == 0x07:                          # switch on / disable operation
            if self.state in ("ready to switch on", "operation enabled"):
                self.state = "switched on"
        elif command & 0x0F == 0x0F:                          # enable operation
            if self.state == "ready to switch on":
                self.state = "switched on"
            elif self.state == "switched on" and not refuse_enable:
                self.state = "operation enabled"


class DriveSet:
    """The drives of one simulated arm on a python-can bus.

    Args:
        bus: A python-can bus (``virtual`` in-process, or one bridged to TCP).
        plant: A topto simulated plant (its robot, mismatch and servo), made by the caller.
        node_ids: One node id per joint, in the robot's joint order.
        scalings: One :class:`~topto.plants.can.cia402.DriveScaling` per joint.
        home: Joint positions the arm is at when the simulator starts [rad].
        max_torque: Per joint, the torque above which the drive trips [N·m] (None: 3× the
            joint's rated torque × gear ratio).
        faults: Faults to inject.
        seed: Seed of the torque sensor's noise.
    """

    def __init__(self, bus, plant, node_ids, scalings, home, *, max_torque=None, faults=(), seed: int = 0):
        self.bus, self.plant, self.robot = bus, plant, plant.robot
        self.nodes = [_Node(n, s, 0) for n, s in zip(node_ids, scalings, strict=False)]
        for k, node in enumerate(self.nodes):
            s = node.scaling
            limit = 3 * s.gear_ratio * s.rated_torque if max_torque is None else max_torque[k]
            node.od[C.OD.MAX_TORQUE, 0] = min(65535, int(round(limit / s.torque_step)))
        self.by_id = {node.id: node for node in self.nodes}
        self.faults = list(faults)
        self.q = np.asarray(home, dtype=float).copy()
        self.history = None                 # last four targets [rad], (4, dof)
        self.enabled_syncs = 0
        self.enables = 0                    # times the drives were enabled (runs)
        self.seed = seed
        self.runs_before = 0                # runs of earlier sessions (a resumed plan)
        self.rng = np.random.default_rng(seed)
        self.true_torque = []               # (t, tau) at each SYNC in motion, for tests
        self._stop = threading.Event()
        self._thread = None
        # A simulator with its own servo (MuJoCo, PyBullet) tracks in closed loop; Pinocchio is ideal.
        self._servo = isinstance(plant, ServoPlant) and plant.tracking == "closed-loop"

    # Running -----------------------------------------------------------------------------
    def start(self) -> "DriveSet":
        self._thread = threading.Thread(target=self._run, name="topto-servo-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop answering, release the bus and the backing plant."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._thread is None or not self._thread.is_alive():
            self.bus.shutdown()
            self.plant.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError:
                break
            if msg is None or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            try:
                self.handle(msg)
            except Exception:           # a simulator bug must look like a drive fault, not silence
                for node in self.nodes:
                    self._fault(node, 0x6100)

    def _send(self, cob_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except can.CanError:
            pass

    # Frames -----------------------------------------------------------------------------
    def handle(self, msg) -> None:
        cob = msg.arbitration_id
        if cob == 0x000:
            self._nmt(bytes(msg.data))
        elif cob == 0x080:
            self._sync()
        elif 0x601 <= cob <= 0x67F and cob - 0x600 in self.by_id:
            self._sdo(self.by_id[cob - 0x600], bytes(msg.data))
        else:
            for node in self.nodes:
                if cob == node.od[C.OD.RPDO1_COMM, 1] and node.nmt == C.NMT.OPERATIONAL:   # valid: bit 31 clear
                    self._rpdo(node, bytes(msg.data))

    def _nmt(self, data: bytes) -> None:
        if len(data) != 2:
            return
        command, target = data
        for node in self.nodes:
            if target not in (0, node.id):
                continue
            if command == C.NMT.START:
                node.nmt = C.NMT.OPERATIONAL
            elif command == C.NMT.STOP:
                node.nmt = C.NMT.STOPPED
            elif command == C.NMT.PRE_OPERATIONAL:
                node.nmt = C.NMT.PRE_OP
            elif command in (C.NMT.RESET_NODE, C.NMT.RESET_COMMUNICATION):
                node.nmt = C.NMT.PRE_OP
                node.state = "switch on disabled"
                self._send(0x700 + node.id, bytes([C.NMT.BOOTUP]))

    def _sdo(self, node: _Node, data: bytes) -> None:
        if len(data) != 8:          # CiA 301: every SDO frame carries 8 bytes; answered, never a fault
            index, sub = struct.unpack_from("<HB", data.ljust(4, b"\0"), 1)
            return self._send(0x580 + node.id, C.sdo_abort(index, sub, C.ABORT_COMMAND))
        command, index, sub = struct.unpack_from("<BHB", data)
        reply = 0x580 + node.id
        key = (index, sub)
        if index == C.OD.STATUSWORD:
            node.od[key] = node.statusword()
        if index == C.OD.POSITION_ACTUAL and self.history is None:     # at rest: where the arm is now
            node.od[key] = node.scaling.counts(self.q[self.nodes.index(node)])
        if command & 0xE0 == 0x40:                                  # upload (read)
            if key not in node.od:
                return self._send(reply, C.sdo_abort(index, sub, C.ABORT_NO_OBJECT))
            bits, signed = self._size(index, sub)
            raw = int(node.od[key]).to_bytes(bits // 8, "little", signed=signed)
            n = len(raw)
            return self._send(reply, struct.pack("<BHB", 0x43 | ((4 - n) << 2), index, sub)
                              + raw + bytes(4 - n))
        if command & 0xE0 == 0x20:                                  # download (write)
            if key not in node.od:
                return self._send(reply, C.sdo_abort(index, sub, C.ABORT_NO_OBJECT))
            if index in READ_ONLY:
                return self._send(reply, C.sdo_abort(index, sub, C.ABORT_READ_ONLY))
            n = 4 - ((command >> 2) & 0x3) if command & 0x01 else 4
            bits, signed = self._size(index, sub)
            value = int.from_bytes(data[4:4 + n], "little", signed=signed)
            if index == C.OD.MODES_OF_OPERATION and value != C.CSP:
                return self._send(reply, C.sdo_abort(index, sub, C.ABORT_VALUE_RANGE))
            comm = {C.OD.RPDO1_MAPPING: C.OD.RPDO1_COMM, C.OD.TPDO1_MAPPING: C.OD.TPDO1_COMM}.get(index)
            if comm is not None and not node.od[comm, 1] & C.PDO_INVALID:
                # CiA 301: a PDO is remapped only while invalid (COB-ID bit 31 set).
                return self._send(reply, C.sdo_abort(index, sub, C.ABORT_STATE))
            node.od[key] = value
            if index == C.OD.MODES_OF_OPERATION:
                node.od[C.OD.MODES_DISPLAY, 0] = value
            if index == C.OD.CONTROLWORD:
                node.apply_controlword(value, self._refuses_enable(node))
                self._brake_unless_enabled()
            return self._send(reply, struct.pack("<BHB", 0x60, index, sub) + bytes(4))
        self._send(reply, C.sdo_abort(index, sub, C.ABORT_GENERAL))

    @staticmethod
    def _size(index: int, sub: int) -> tuple[int, bool]:
        if index in OBJECTS:
            return OBJECTS[index]
        if index == C.OD.INTERPOLATION_PERIOD:
            return (8, sub == 2)
        if index in (C.OD.RPDO1_COMM, C.OD.TPDO1_COMM):
            return (32, False) if sub == 1 else (8, False)
        return (8, False) if sub == 0 else (32, False)              # mappings

    def _rpdo(self, node: _Node, data: bytes) -> None:
        layout = node.layout(C.OD.RPDO1_MAPPING)
        if len(data) != layout.size:
            return
        for (index, sub, _, _), value in zip(layout.entries, layout.unpack(data), strict=False):
            node.od[index, sub] = value
            if index == C.OD.CONTROLWORD:
                node.apply_controlword(value, self._refuses_enable(node))
                self._brake_unless_enabled()

    def _brake_unless_enabled(self) -> None:
        """A drive out of Operation Enabled: the brakes hold the arm where it is (at rest).
        Every drive enabled: the servo takes the arm over, at rest (settling now, not in a SYNC)."""
        enabled = all(n.state == "operation enabled" for n in self.nodes)
        if self.history is not None and not enabled:
            self.history = None
        elif self.history is None and enabled:
            self._take_over()

    def _take_over(self) -> None:
        # The drives' position loops start on their targets (0x607A): a master that did not
        # set them to the actual positions makes the arm jump, as a real drive would.
        targets = np.array([n.scaling.radians(n.od[C.OD.TARGET_POSITION, 0]) for n in self.nodes])
        self.history = np.repeat(targets[None, :], 4, axis=0)
        if self._servo:
            self.plant.start_servo(self.q)
        self.enabled_syncs = 0
        self.enables += 1
        # One noise stream per run, as the other simulated plants: a resumed session goes on.
        self.rng = np.random.default_rng([self.seed, self.runs_before + self.enables - 1])

    def _refuses_enable(self, node: _Node) -> bool:
        return any(f.kind == "no-enable" and f.node == node.id and self.enables >= f.after for f in self.faults)

    # The cycle ------------------------------------------------------------------------------
    def _sync(self) -> None:
        if not any(node.nmt == C.NMT.OPERATIONAL for node in self.nodes):
            return
        moving = all(node.state == "operation enabled" for node in self.nodes)
        tau = np.zeros(len(self.nodes))
        if moving:
            target = np.array([node.scaling.radians(node.od[C.OD.TARGET_POSITION, 0]) for node in self.nodes])
            if self.history is None:                 # enabled by RPDO controlword
                self._take_over()
            self.history = np.vstack([self.history[1:], target])
            tau = self._advance()
            reference = self.history[1].copy()          # where the arm should be at this SYNC
            self.enabled_syncs += 1
            if not np.all(np.isfinite(tau)) or np.max(np.abs(self.q_at_sync - reference)) > 0.5:
                tau = np.nan_to_num(tau, nan=0.0, posinf=0.0, neginf=0.0)
                for node in self.nodes:                 # the arm left its setpoints: following error
                    self._fault(node, 0x8611)
            for k, node in enumerate(self.nodes):
                limit = node.od[C.OD.MAX_TORQUE, 0] * node.scaling.torque_step
                if abs(tau[k]) > limit:
                    self._fault(node, 0x8311)
            for fault in self.faults:
                node = self.by_id[fault.node]
                if self.enabled_syncs > fault.after and node.state == "operation enabled":
                    if fault.kind == "sync-loss":
                        self._fault(node, 0x8700)
                    elif fault.kind == "disable":
                        node.state = "switch on disabled"
                        self._brake_unless_enabled()
        else:
            self.history = None                      # brakes hold the arm
        period = self._period()
        measured = self.plant.perturbation.sensor(tau, self.rng) if moving else tau
        for k, node in enumerate(self.nodes):
            node.od[C.OD.POSITION_ACTUAL, 0] = node.scaling.counts(self.q_at_sync[k] if moving else self.q[k])
            node.od[C.OD.TORQUE_ACTUAL, 0] = node.scaling.permille(measured[k])
            node.od[C.OD.STATUSWORD, 0] = node.statusword()
            stopped = any(f.kind == "tpdo-stop" and f.node == node.id and self.enabled_syncs > f.after
                          for f in self.faults)
            valid = not node.od[C.OD.TPDO1_COMM, 1] & C.PDO_INVALID
            if node.nmt == C.NMT.OPERATIONAL and not stopped and valid:
                layout = node.layout(C.OD.TPDO1_MAPPING)
                values = [node.od[index, sub] for index, sub, _, _ in layout.entries]
                self._send(node.od[C.OD.TPDO1_COMM, 1] & 0x7FF, layout.pack(*values))
        if moving:
            self.true_torque.append((self.enabled_syncs * period, tau))

    def _period(self) -> float:
        node = self.nodes[0]
        value = node.od[C.OD.INTERPOLATION_PERIOD, 1] * 10.0 ** node.od[C.OD.INTERPOLATION_PERIOD, 2]
        return value if value > 0 else 1e-3

    def _advance(self) -> np.ndarray:
        """Move the arm through one cycle on the interpolated setpoints; return the torque
        at the cycle's start (the SYNC instant) and keep the position there in ``q_at_sync``."""
        period = self._period()
        p0, p1, p2, p3 = self.history
        if self._servo:
            steps = max(1, int(round(period / self.plant.timestep)))
        else:
            steps = 1
        first_tau = None
        for i in range(steps):
            q, qd, qdd = _bspline(p0, p1, p2, p3, i / steps, period)
            if self._servo:
                ff = inverse_dynamics(self.robot.model, self.robot.data, q, qd, qdd)[0]
                actual, command = self.plant.servo_step(q, qd, ff)
            else:                                    # a perfect servo: exactly on the reference
                actual, command = q, self.plant.true_torque(q, qd, qdd)
            if i == 0:
                self.q_at_sync, first_tau = actual.copy(), command.copy()
        # Where the arm is at the next SYNC (only the drives see it move in between).
        self.q = self.plant.servo_position() if self._servo else _bspline(p0, p1, p2, p3, 1.0, period)[0]
        return first_tau

    def _fault(self, node: _Node, code: int) -> None:
        if node.state == "fault":
            return
        node.state = "fault"
        self._brake_unless_enabled()
        node.od[C.OD.ERROR_CODE, 0] = code
        node.od[C.OD.ERROR_REGISTER, 0] = 0x01
        self._send(0x080 + node.id, struct.pack("<HB5x", code, 0x01))


def _bspline(p0, p1, p2, p3, u: float, period: float):
    """Position, velocity, acceleration of the uniform cubic B-spline segment near p1 → p2 at u.

    An interpolating cubic (Catmull–Rom) overshoots a jump of acceleration by half of it,
    and a time-optimal trajectory is made of such jumps; the B-spline's acceleration is
    a local average of the setpoints' second differences, never beyond them, and its
    position is within T²/6 · |q̈| of the setpoints (5e-5 rad at 2 ms and 70 rad/s²).
    """
    v = 1.0 - u
    q = (v ** 3 * p0 + (3 * u ** 3 - 6 * u ** 2 + 4) * p1 + (-3 * u ** 3 + 3 * u ** 2 + 3 * u + 1) * p2
         + u ** 3 * p3) / 6.0
    qd = (-v ** 2 * p0 + (3 * u ** 2 - 4 * u) * p1 + (-3 * u ** 2 + 2 * u + 1) * p2 + u ** 2 * p3) / (2 * period)
    qdd = (v * p0 + (3 * u - 2) * p1 + (1 - 3 * u) * p2 + u * p3) / period ** 2
    return q, qd, qdd


def simulated_scalings(torque_limit, gear_ratio, counts_per_rev: int) -> list[C.DriveScaling]:
    """The simulated motors: rated torque ≈ half the joint's torque limit over the gear (a 2×
    peak), in whole mN·m as 0x6076 holds it (so the master's scaling is the drive's)."""
    return [C.DriveScaling(float(g), int(counts_per_rev), max(1, round(float(t) / float(g) / 2.0 * 1000)) / 1000.0)
            for g, t in zip(gear_ratio, torque_limit, strict=False)]


#: The simulated plants a drive simulator can stand on, imported on first use.
BACKING_PLANTS = {
    "pinocchio": "topto.plants.pinocchio_plant:PinocchioPlant",
    "mujoco": "topto.plants.mujoco_plant:MujocoPlant",
    "pybullet": "topto.plants.pybullet_plant:PybulletPlant",
}


def start_drives(channel: str, robot, simulate: str, *, mismatch, torque_limit, velocity_limit, node_ids,
                 gear_ratio, counts_per_rev: int, trip: float = 2.0, faults=(), seed: int = 0,
                 control_period: float = 1e-3) -> DriveSet:
    """A running :class:`DriveSet` on the virtual bus ``channel``, backed by the simulated plant
    ``simulate`` (one of :data:`BACKING_PLANTS`)."""
    from topto.core.errors import ConfigError

    torque_limit = np.asarray(torque_limit, dtype=float)
    if torque_limit.shape != (robot.dof,) or not np.all(np.isfinite(torque_limit)) or np.any(torque_limit <= 0):
        raise ConfigError(f"drive simulator: torque limits must be {robot.dof} positive numbers")
    if simulate not in BACKING_PLANTS:
        raise ConfigError(f"the drive simulator needs a simulated plant (mujoco, pybullet, pinocchio), "
                          f"got {simulate!r}")
    where = "drive simulator: "
    gear_ratio = [check_number(g, "gear ratio", 0, 1e6, lo_open=True, where=where) for g in gear_ratio]
    counts_per_rev = check_number(counts_per_rev, "counts per rev", 1, 2 ** 31, integer=True, where=where)
    trip = check_number(trip, "trip", 1, 100, unit="× the torque limit", where=where)
    parsed = []
    for item in ([faults] if isinstance(faults, str) else list(faults)):
        try:
            parsed.append(item if isinstance(item, Fault) else parse_fault(item))
        except ValueError as exc:
            raise ConfigError(f"drive simulator: {exc}") from None
        if parsed[-1].node not in node_ids:
            raise ConfigError(f"drive simulator: fault {item!r} names node {parsed[-1].node}, not one of "
                              f"{', '.join(map(str, node_ids))}")
    module, _, name = BACKING_PLANTS[simulate].partition(":")
    backing = getattr(importlib.import_module(module), name)(
        robot, control_period=control_period, seed=seed, mismatch=mismatch, torque_limit=torque_limit,
        velocity_limit=velocity_limit)
    home = np.clip(np.zeros(robot.dof), robot.position_lower, robot.position_upper)
    scalings = simulated_scalings(torque_limit, gear_ratio, counts_per_rev)
    bus = can.Bus(interface="virtual", channel=channel)
    drives = DriveSet(bus, backing, node_ids, scalings, home, max_torque=trip * torque_limit, faults=parsed,
                      seed=seed)
    for node in drives.nodes:        # a drive's own position actual at power-on
        node.od[C.OD.POSITION_ACTUAL, 0] = node.od[C.OD.TARGET_POSITION, 0] = node.scaling.counts(
            home[drives.nodes.index(node)])
    return drives.start()

