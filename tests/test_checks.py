"""``topto.core.checks``: the one check of a user's number (type, range, one line)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topto.core.checks import check_number, describe_range, is_number
from topto.core.errors import ConfigError


@pytest.mark.parametrize("value", [True, False, np.bool_(True), math.nan, math.inf, -math.inf, np.float64("nan"),
                                   "1", None, [1], 1 + 0j])
def test_bools_nan_inf_and_non_numbers_are_not_numbers(value):
    assert not is_number(value)
    with pytest.raises(ConfigError):
        check_number(value, "x")


@pytest.mark.parametrize("value", [0, -3, 2.5, np.int64(4), np.float32(0.5), 10 ** 6])
def test_numbers(value):
    assert is_number(value)
    assert check_number(value, "x") == value
    assert type(check_number(value, "x")) is float


def test_integers_refuse_floats_and_come_back_as_int():
    assert check_number(np.int64(3), "n", integer=True) == 3
    assert type(check_number(np.int64(3), "n", integer=True)) is int
    for value in (1.0, 1.5, True, "1"):
        with pytest.raises(ConfigError, match=r"^n must be an integer, got "):
            check_number(value, "n", integer=True)


@pytest.mark.parametrize("value, ok", [(0, True), (1, True), (-1e-12, False), (1 + 1e-12, False)])
def test_closed_bounds(value, ok):
    if ok:
        assert check_number(value, "eps", 0, 1) == value
    else:
        with pytest.raises(ConfigError, match=r"^eps must be a number in \[0, 1\], got "):
            check_number(value, "eps", 0, 1)


def test_open_bounds():
    with pytest.raises(ConfigError, match=r"alpha must be a number in \(0, 1\], got 0$"):
        check_number(0, "alpha", 0, 1, lo_open=True)
    with pytest.raises(ConfigError, match=r"gamma must be a number in \[0, 1\), got 1$"):
        check_number(1, "gamma", 0, 1, hi_open=True)
    assert check_number(1, "alpha", 0, 1, lo_open=True) == 1.0


def test_one_sided_bounds_and_odd():
    with pytest.raises(ConfigError, match=r"^seed must be an integer ≥ 0, got -1$"):
        check_number(-1, "seed", 0, integer=True)
    with pytest.raises(ConfigError, match=r"^x must be a number > 0, got 0$"):
        check_number(0, "x", 0, lo_open=True)
    with pytest.raises(ConfigError, match=r"^x must be a number ≤ 2, got 3$"):
        check_number(3, "x", hi=2)
    with pytest.raises(ConfigError, match=r"^w must be an odd integer in \[1, 101\], got 4$"):
        check_number(4, "w", 1, 101, odd=True)
    assert check_number(5, "w", 1, 101, odd=True) == 5


def test_the_message_names_the_owner_the_unit_and_the_value_on_one_line():
    with pytest.raises(ConfigError) as info:
        check_number("0.5ms", "control_period", 0, 1, lo_open=True, unit="s", where="mujoco plant: ")
    assert str(info.value) == "mujoco plant: control_period must be a number in (0, 1] s, got '0.5ms'"
    with pytest.raises(ConfigError) as info:
        check_number("x" * 100 + "\n", "name")
    assert "\n" not in str(info.value) and len(str(info.value)) < 100


def test_big_powers_of_two_are_shown_as_such():
    assert describe_range(0, 2 ** 63, integer=True, hi_open=True) == "an integer in [0, 2^63)"
    assert describe_range(1e-5, 0.1, unit="s") == "a number in [1e-05, 0.1] s"
    assert describe_range(10_000, 1_000_000, integer=True) == "an integer in [10000, 1000000]"
