"""CANopen (CiA 301) and the CiA 402 drive profile: what the servo plant and the drive
simulator both speak, with no bus library in it.

Frames (11-bit identifiers, node id n = 1…127):

============  ============  =======================================================
COB-ID        bytes         content
============  ============  =======================================================
0x000         2             NMT: command (0x01 start, 0x80 pre-operational, 0x81 reset), node (0 = all)
0x080         0             SYNC
0x080 + n     8             EMCY: error code (u16), error register (u8), 5 bytes vendor
0x180 + n     8             TPDO1 (drive → master): statusword u16, position actual i32, torque actual i16
0x200 + n     6             RPDO1 (master → drive): controlword u16, target position i32
0x580 + n     8             SDO response (drive → master)
0x600 + n     8             SDO request (master → drive)
0x700 + n     1             heartbeat / boot-up: NMT state
============  ============  =======================================================

All values little-endian. Scaling (:class:`DriveScaling`): a position in encoder
counts is ``q [rad] · gear_ratio · counts_per_rev / 2π``; a torque actual (0x6077) is
in per-mille of the motor's rated torque (0x6076, in mN·m), so the joint torque is
``value / 1000 · rated_torque · gear_ratio``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["OD", "STATE", "statusword_state", "controlword_for", "DriveScaling", "frame_bits",
           "BusLoad", "bus_load", "fitting_cycle", "sdo_download_request", "sdo_upload_request",
           "parse_sdo_response", "sdo_abort", "EMCY_CODES", "RPDO", "TPDO", "NMT"]


class OD:
    """Object dictionary indices used (CiA 301 communication, CiA 402 drive profile)."""

    ERROR_REGISTER = 0x1001
    COMM_CYCLE_PERIOD = 0x1006        # u32 [µs]
    RPDO1_COMM = 0x1400               # sub 1: COB-ID u32, sub 2: transmission type u8
    RPDO1_MAPPING = 0x1600            # sub 0: count, sub 1…: (index << 16 | sub << 8 | bits)
    TPDO1_COMM = 0x1800
    TPDO1_MAPPING = 0x1A00
    ERROR_CODE = 0x603F               # u16, last fault
    CONTROLWORD = 0x6040              # u16
    STATUSWORD = 0x6041               # u16
    MODES_OF_OPERATION = 0x6060       # i8, 8 = cyclic synchronous position
    MODES_DISPLAY = 0x6061            # i8
    POSITION_ACTUAL = 0x6064          # i32 [counts]
    MAX_TORQUE = 0x6072               # u16 [‰ of rated torque]: the drive trips above it
    RATED_TORQUE = 0x6076             # u32 [mN·m], motor side
    TORQUE_ACTUAL = 0x6077            # i16 [‰ of rated torque]
    TARGET_POSITION = 0x607A          # i32 [counts]
    INTERPOLATION_PERIOD = 0x60C2     # sub 1: value u8, sub 2: exponent i8 (seconds = value·10^exp)


#: Modes of operation (0x6060).
CSP = 8
#: COB-ID bit 31 of a PDO communication parameter: the PDO is not valid (CiA 301).
PDO_INVALID = 0x80000000

#: The CiA 402 power state machine's states, decoded from the statusword.
STATE = ("not ready to switch on", "switch on disabled", "ready to switch on", "switched on",
         "operation enabled", "quick stop active", "fault reaction active", "fault")


def statusword_state(statusword: int) -> str:
    """The state a statusword reports (CiA 402 Table 30)."""
    low = statusword & 0x4F
    if low == 0x00:
        return "not ready to switch on"
    if low == 0x40:
        return "switch on disabled"
    if low == 0x0F:
        return "fault reaction active"
    if low == 0x08:
        return "fault"
    low = statusword & 0x6F
    return {0x21: "ready to switch on", 0x23: "switched on", 0x27: "operation enabled",
            0x07: "quick stop active"}.get(low, f"unknown (0x{statusword:04X})")


#: Controlword commands (CiA 402 Table 28).
SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, DISABLE_VOLTAGE, QUICK_STOP, FAULT_RESET = (
    0x0006, 0x0007, 0x000F, 0x0000, 0x0002, 0x0080)


def controlword_for(state: str) -> int | None:
    """The controlword that takes a drive in ``state`` one step towards Operation Enabled."""
    return {"switch on disabled": SHUTDOWN, "ready to switch on": SWITCH_ON,
            "switched on": ENABLE_OPERATION, "fault": FAULT_RESET,
            "quick stop active": DISABLE_VOLTAGE, "operation enabled": ENABLE_OPERATION}.get(state)


class NMT:
    START, STOP, PRE_OPERATIONAL, RESET_NODE, RESET_COMMUNICATION = 0x01, 0x02, 0x80, 0x81, 0x82
    #: Heartbeat / boot-up states.
    BOOTUP, STOPPED, OPERATIONAL, PRE_OP = 0x00, 0x04, 0x05, 0x7F


#: Emergency error codes topto's drives send (CiA 301 / CiA 402).
EMCY_CODES = {
    0x8311: "excess torque (over-torque trip)",
    0x8700: "SYNC lost (no SYNC within the watchdog time)",
    0x8611: "following error",
    0x6100: "internal software error",
    0x0000: "error reset / no error",
}


@dataclass(frozen=True)
class PdoLayout:
    """A PDO's mapped objects: ``(index, subindex, bits, signed)`` in order."""

    entries: tuple

    @property
    def size(self) -> int:
        """Bytes of the PDO."""
        return sum(bits for _, _, bits, _ in self.entries) // 8

    @property
    def format(self) -> str:
        codes = {(16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i",
                 (8, False): "B", (8, True): "b"}
        return "<" + "".join(codes[bits, signed] for _, _, bits, signed in self.entries)

    def pack(self, *values) -> bytes:
        return struct.pack(self.format, *values)

    def unpack(self, data: bytes) -> tuple:
        return struct.unpack(self.format, bytes(data))

    def mapping_values(self) -> list[int]:
        """The u32 entries to write to 0x16xx / 0x1Axx subindices 1…."""
        return [(index << 16) | (sub << 8) | bits for index, sub, bits, _ in self.entries]


#: RPDO1: controlword, target position (6 bytes).
RPDO = PdoLayout(((OD.CONTROLWORD, 0, 16, False), (OD.TARGET_POSITION, 0, 32, True)))
#: TPDO1: statusword, position actual, torque actual (8 bytes).
TPDO = PdoLayout(((OD.STATUSWORD, 0, 16, False), (OD.POSITION_ACTUAL, 0, 32, True),
                  (OD.TORQUE_ACTUAL, 0, 16, True)))


@dataclass(frozen=True)
class DriveScaling:
    """How one drive's units map to the joint's.

    Attributes:
        gear_ratio: Motor turns per joint turn [-].
        counts_per_rev: Encoder counts per motor turn (e.g. 2^20 for a 20-bit encoder).
        rated_torque: Motor rated torque (0x6076) [N·m], motor side.
    """

    gear_ratio: float = 100.0
    counts_per_rev: int = 1 << 20
    rated_torque: float = 1.0

    def counts(self, q: float) -> int:
        """Joint position [rad] → target position [counts] (rounded)."""
        return int(round(q * self.gear_ratio * self.counts_per_rev / (2 * math.pi)))

    def radians(self, counts: int) -> float:
        """Position actual [counts] → joint position [rad]."""
        return counts * 2 * math.pi / (self.gear_ratio * self.counts_per_rev)

    def permille(self, tau: float) -> int:
        """Joint torque [N·m] → torque actual [‰ of rated torque], rounded, within int16."""
        value = int(round(tau / (self.gear_ratio * self.rated_torque) * 1000.0))
        return max(-32768, min(32767, value))

    def newton_metres(self, permille: int) -> float:
        """Torque actual [‰ of rated] → joint torque [N·m]."""
        return permille / 1000.0 * self.rated_torque * self.gear_ratio

    @property
    def torque_step(self) -> float:
        """Joint torque of one unit of torque actual (the quantisation) [N·m]."""
        return self.rated_torque * self.gear_ratio / 1000.0


# Bus load ---------------------------------------------------------------------------------
def frame_bits(data_bytes: int) -> int:
    """Worst-case length of a classical CAN frame with an 11-bit identifier [bits]:
    44 fixed bits + 8 per data byte + the worst case of bit stuffing over the
    34 + 8n stuffable bits, + 3 bits of interframe space."""
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class BusLoad:
    """Bits one cycle puts on the bus, and what fraction of the cycle they take."""

    axes: int
    bitrate: int
    cycle_s: float
    bits: int

    @property
    def load(self) -> float:
        return self.bits / (self.bitrate * self.cycle_s)

    @property
    def minimum_cycle_s(self) -> float:
        """The shortest cycle these frames fit in at 100% load [s]."""
        return self.bits / self.bitrate


def bus_load(axes: int, bitrate: int, cycle_s: float) -> BusLoad:
    """Load of one CSP cycle: SYNC, one RPDO and one TPDO per axis."""
    bits = frame_bits(0) + axes * (frame_bits(RPDO.size) + frame_bits(TPDO.size))
    return BusLoad(axes, bitrate, cycle_s, bits)


def fitting_cycle(axes: int, bitrate: int, base_period: float, max_load: float) -> float:
    """The shortest multiple of ``base_period`` [s] whose cycle stays under ``max_load``."""
    need = bus_load(axes, bitrate, 1.0).bits / (bitrate * max_load)
    return base_period * max(1, math.ceil(need / base_period - 1e-9))


# SDO (expedited transfers, up to 4 bytes) ---------------------------------------------------
def sdo_download_request(index: int, sub: int, data: bytes) -> bytes:
    """An expedited "initiate download" request writing ``data`` (1–4 bytes)."""
    n = len(data)
    if not 1 <= n <= 4:
        raise ValueError("an expedited SDO carries 1 to 4 bytes")
    command = 0x23 | ((4 - n) << 2)
    return struct.pack("<BHB", command, index, sub) + data + bytes(4 - n)


def sdo_upload_request(index: int, sub: int) -> bytes:
    return struct.pack("<BHB", 0x40, index, sub) + bytes(4)


def sdo_abort(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


#: SDO abort codes used.
ABORT_NO_OBJECT, ABORT_READ_ONLY, ABORT_VALUE_RANGE, ABORT_GENERAL, ABORT_STATE, ABORT_COMMAND = (
    0x06020000, 0x06010002, 0x06090030, 0x08000000, 0x08000022, 0x05040001)


def parse_sdo_response(data: bytes) -> tuple[str, int, int, bytes | int]:
    """``(kind, index, sub, payload)``: kind ``upload`` (payload: the bytes),
    ``download`` (payload: b""), or ``abort`` (payload: the abort code)."""
    command, index, sub = struct.unpack_from("<BHB", bytes(data))
    if command == 0x80:
        return "abort", index, sub, struct.unpack_from("<I", bytes(data), 4)[0]
    if command == 0x60:
        return "download", index, sub, b""
    if command & 0xE0 == 0x40 and command & 0x02:           # expedited upload response
        n = 4 - ((command >> 2) & 0x3) if command & 0x01 else 4
        return "upload", index, sub, bytes(data[4:4 + n])
    raise ValueError(f"unsupported SDO response 0x{command:02X}")
