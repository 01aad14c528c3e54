"""Errors raised by topto.

Every error a user can cause derives from :class:`ToptoError`; the CLI prints
its message on one line and exits non-zero, with no traceback. Subclasses live
here so that plugins can raise them without importing heavy modules.
"""

from __future__ import annotations

import difflib

__all__ = [
    "one_line",
    "ToptoError",
    "UnknownNameError",
    "ConfigError",
    "PathError",
    "RobotError",
    "GridTooLargeError",
    "LearningError",
    "InfeasiblePath",
    "PlantError",
    "BackendMissingError",
    "first_line",
    "read_text",
    "parse_toml",
]


class ToptoError(Exception):
    """Base class of every error topto reports to a user."""


class UnknownNameError(ToptoError, KeyError):
    """A plugin name (plant, path, learner, robot, ...) that is not registered.

    It is also a ``KeyError`` so that registry look-ups behave like mappings.
    ``note`` is added at the end (e.g. the plugins that failed to load, one of
    which may have been meant to register the name).
    """

    def __init__(self, kind: str, name: str, known: list[str], note: str = ""):
        self.kind, self.name, self.known = kind, name, sorted(known)
        close = difflib.get_close_matches(name, self.known, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        note = f"; {note}" if note else ""
        super().__init__(f"unknown {kind} '{name}'{hint} (known: {', '.join(self.known) or 'none'}){note}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


class ConfigError(ToptoError, ValueError):
    """An option or configuration value that is malformed or out of range."""


class PathError(ToptoError, ValueError):
    """A path that cannot be built: unreadable file, bad values, unreachable point."""


class RobotError(ToptoError, ValueError):
    """A robot description that cannot be used."""


class GridTooLargeError(ToptoError, MemoryError):
    """A phase-plane grid whose tables would not fit in this machine's memory."""


class LearningError(ToptoError, RuntimeError):
    """A learner that found no trajectory (infeasible problem, episode cap)."""


class InfeasiblePath(LearningError):
    """No time law can follow the path within the limits (e.g. gravity alone exceeds one)."""


class PlantError(ToptoError, RuntimeError):
    """A plant that failed during an execution or returned an invalid measurement.

    Attributes:
        kind: What stopped the run: ``fault`` (default), ``over-torque`` (the torque
            trip), ``emcy``, ``tpdo-timeout``, ``no-enable`` (drives).
        measurement: The samples measured before the failure (a partial
            :class:`~topto.core.measurement.Measurement`), or None.
    """

    kind: str = "fault"
    measurement = None


class DriveFault(PlantError):
    """A drive stopped a run: EMCY, fault state, missing TPDO, never enabled (servo plants).

    Attributes:
        node: CANopen node id of the drive.
        kind: ``over-torque``, ``emcy``, ``fault``, ``tpdo-timeout`` or ``no-enable``.
        code: The EMCY error code, if any.
        measurement: The samples received before the fault (a partial
            :class:`~topto.core.measurement.Measurement`), or None.
    """

    def __init__(self, message: str, *, node: int | None = None, kind: str = "fault", code: int | None = None,
                 measurement=None):
        super().__init__(message)
        self.node, self.kind, self.code, self.measurement = node, kind, code, measurement


class Interrupted(ToptoError, KeyboardInterrupt):
    """The user stopped a plan (Ctrl-C); the message says what was kept and how to go on."""


class MeasurementPending(PlantError):
    """A plant handed the trajectory out and waits for its measurement (file exchange).

    Not a failure: ``topto plan --resume DIR`` goes on once the measurement is there.
    """


class BackendMissingError(ToptoError, ImportError):
    """A plugin whose simulator or bus library is not installed."""


def one_line(value, limit: int = 200) -> str:
    """``value`` as text on one line (whitespace runs collapsed), at most ``limit`` characters:
    what a message may quote of a file's content without flooding or breaking the line."""
    return " ".join(str(value).split())[:limit]


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type name if it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def read_text(path: str, what: str, error: type[ToptoError]) -> str:
    """The UTF-8 text of a user's file; ``error`` (one line) if missing or unreadable.

    A leading byte-order mark (Windows editors, spreadsheets) is dropped: invisible to
    the user, it would otherwise make TOML, JSON and CSV headers fail at "line 1, column 1".

    Args:
        path: The file.
        what: What the file is, for the message (e.g. ``"path file"``).
        error: The ToptoError subclass to raise.
    """
    import os

    if not os.path.isfile(path):
        raise error(f"{what} not found: {path}")
    try:
        with open(path, encoding="utf-8") as fh:
            return fh.read().removeprefix("\ufeff")
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"cannot read {what} {path}: {exc}") from None


def parse_toml(text: str, where: str, error: type[ToptoError] = ConfigError) -> dict:
    """The table of a TOML document; ``error`` in one line, ``{where}: malformed TOML (…)``,
    when it is not TOML or nests too deeply for the parser.

    Args:
        text: The document.
        where: Its name in the message (a file name, ``mismatch profile FILE``).
        error: The ToptoError subclass to raise.
    """
    import tomllib

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: malformed TOML ({exc})") from None
    except RecursionError:
        raise error(f"{where}: malformed TOML (nested too deeply)") from None
