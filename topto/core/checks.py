"""The one check of a number a user gives topto: its type, its range, one line when wrong.

Every option of topto, a plant or a learner that takes a number checks it here, so that
``True`` is never taken for 1, NaN never passes a range, and every message reads the same::

    check_number(0, "seed", 0, 2 ** 63, integer=True, hi_open=True)   # → 0
    check_number(-1, "seed", 0, 2 ** 63, integer=True, hi_open=True)
    # ConfigError: seed must be an integer in [0, 2^63), got -1
"""

from __future__ import annotations

import math
import numbers
import re

from topto.core.errors import ConfigError

__all__ = ["is_number", "check_number", "describe_range", "parse_number", "has_bool"]

#: A decimal number as a file or a command line writes it, ASCII digits only.
_DECIMAL = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|[+-]?(?:nan|inf|infinity)", re.IGNORECASE | re.ASCII)


def parse_number(text: str) -> float:
    """``float(text)`` for a plain decimal (surrounding blanks allowed), nothing else.

    Python's ``float`` also reads ``"1_0"`` as 10 and ``"١"`` (an Arabic-Indic digit) as 1:
    a typo or a pasted character would silently become a limit or a waypoint.

    Raises:
        ValueError: ``text`` is not a decimal number.
    """
    stripped = text.strip()
    if not _DECIMAL.fullmatch(stripped):
        raise ValueError(f"not a number: {text!r}")
    return float(stripped)


def has_bool(data) -> bool:
    """Whether ``data`` (nested lists) holds a bool: JSON ``true`` is not the number 1."""
    if isinstance(data, list):
        return any(has_bool(v) for v in data)
    return isinstance(data, bool)


def is_number(value, *, integer: bool = False) -> bool:
    """True for a finite real number (an integer if ``integer``), never for a bool.

    NumPy scalars count (``np.int64(3)``, ``np.float32(0.5)``); ``np.bool_`` does not.
    """
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return False
    if integer:
        return isinstance(value, numbers.Integral)
    return isinstance(value, numbers.Real) and math.isfinite(value)


def _bound(x) -> str:
    """A bound as a message shows it: big powers of two as ``2^k``, floats with ``:g``."""
    if isinstance(x, numbers.Integral):
        x = int(x)
        return f"2^{x.bit_length() - 1}" if x >= 2 ** 32 and x & (x - 1) == 0 else str(x)
    return f"{x:g}"


def describe_range(lo=None, hi=None, *, integer: bool = False, lo_open: bool = False,
                   hi_open: bool = False, odd: bool = False, unit: str = "") -> str:
    """What a value must be, as the message says it: ``a number in (0, 1] s``, ``an integer ≥ 0``."""
    what = "an odd integer" if odd else "an integer" if integer else "a number"
    if lo is not None and hi is not None:
        what += f" in {'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}{')' if hi_open else ']'}"
    elif lo is not None:
        what += f" {'>' if lo_open else '≥'} {_bound(lo)}"
    elif hi is not None:
        what += f" {'<' if hi_open else '≤'} {_bound(hi)}"
    return f"{what} {unit}" if unit else what


def check_number(value, name: str, lo=None, hi=None, *, integer: bool = False, lo_open: bool = False,
                 hi_open: bool = False, odd: bool = False, unit: str = "", where: str = "") -> int | float:
    """``value`` checked and returned as a Python ``int`` (``integer``) or ``float``.

    Args:
        value: What the user gave (any type).
        name: The option's name as the message shows it (``seed``, ``alpha``, ``--workers``).
        lo, hi: Bounds; None: unbounded on that side. Closed unless ``lo_open`` / ``hi_open``.
        integer: Require an integer (a float such as ``1.0`` is refused).
        odd: Require an odd integer (implies ``integer``).
        unit: Unit or remark shown after the range (``s``, ``(× the torque limit)``).
        where: Prefix of the message naming the owner (``"mujoco plant: "``, ``"sarsa "``).

    Raises:
        ConfigError: ``{where}{name} must be {describe_range(...)}, got {value!r}`` (one line).
    """
    integer = integer or odd
    ok = is_number(value, integer=integer)
    if ok:
        ok = ((lo is None or (lo < value if lo_open else lo <= value))
              and (hi is None or (value < hi if hi_open else value <= hi))
              and (not odd or value % 2 == 1))
    if not ok:
        shown = repr(value)
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        expected = describe_range(lo, hi, integer=integer, lo_open=lo_open, hi_open=hi_open, odd=odd, unit=unit)
        raise ConfigError(f"{where}{name} must be {expected}, got {shown}")
    return int(value) if integer else float(value)
