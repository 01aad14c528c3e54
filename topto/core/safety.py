"""The check a trajectory passes before any plant receives it.

Nothing over a joint position, velocity, acceleration or jerk limit is ever sent to a
plant: the trajectory is sampled at the plant's own control period and every
sample is compared with the limits. Jerk is the finite difference of the sampled q̈
(from rest before the first sample), what a drive that differentiates its reference sees.
"""

from __future__ import annotations

import numpy as np

from topto.core.errors import ConfigError, ToptoError
from topto.core.jerk import jerk_of
from topto.core.problem import _human, available_memory

__all__ = ["SafetyError", "kinematic_violation", "check_before_execution", "check_sample_count", "MAX_SAMPLES"]

#: Longest trajectory, in control samples, that topto samples and sends (~28 h at 1 ms).
MAX_SAMPLES = 10 ** 8


class SafetyError(ToptoError):
    """A trajectory that must not be sent to a plant."""


def kinematic_violation(sample, joint_names, position_lower, position_upper, velocity,
                        acceleration, tolerance: float = 0.0, jerk=None) -> str | None:
    """The worst limit violation of ``sample`` as a sentence, or None if there is none.

    Args:
        sample: A :class:`~topto.core.trajectory.TrajectorySample`.
        position_lower, position_upper: Joint position limits [rad].
        velocity, acceleration: Joint velocity [rad/s] and acceleration [rad/s²] limits.
        tolerance: Relative slack on velocity, acceleration and jerk (0: none).
        jerk: Joint jerk limits [rad/s³] (None: none), checked on :func:`~topto.core.jerk.jerk_of`.
    """
    checks: list[tuple[str, np.ndarray, np.ndarray, str, np.ndarray | None]] = []
    lower, upper = np.asarray(position_lower, float), np.asarray(position_upper, float)
    below = np.where(np.isfinite(lower), lower - sample.q, -np.inf)
    above = np.where(np.isfinite(upper), sample.q - upper, -np.inf)
    checks.append(("position", np.maximum(below, above), sample.q, "rad", None))
    kinds = [("velocity", sample.qd, velocity, "rad/s"), ("acceleration", sample.qdd, acceleration, "rad/s²")]
    if jerk is not None:
        kinds.append(("jerk", jerk_of(sample), jerk, "rad/s³"))
    for what, values, limit, unit in kinds:
        limit = np.asarray(limit, float)
        checks.append((what, np.abs(values) - limit * (1 + tolerance), values, unit, limit))
    worst = None
    for what, excess, values, unit, limit in checks:
        k, j = np.unravel_index(np.argmax(excess), excess.shape)
        if excess[k, j] > 0 and (worst is None or excess[k, j] > worst[0]):
            bound = (f"limit ±{limit[j]:g}" if limit is not None
                     else f"range [{lower[j]:g}, {upper[j]:g}]")
            worst = (excess[k, j], f"{joint_names[j]} {what} {values[k, j]:.6g} {unit} at "
                                   f"t = {sample.t[k]:.4f} s is outside its {bound}")
    return None if worst is None else worst[1]


def check_before_execution(sample, robot, limits: dict) -> None:
    """Refuse (SafetyError) a trajectory whose ``sample`` leaves a kinematic limit.

    ``sample`` is the trajectory sampled at the plant's control period (or finer).
    """
    problem = kinematic_violation(sample, robot.joint_names, robot.position_lower,
                                  robot.position_upper, limits["velocity"], limits["acceleration"],
                                  jerk=limits.get("jerk"))
    if problem:
        raise SafetyError(f"not sent to the plant: {problem}")


def check_sample_count(trajectory, dof: int, period: float) -> None:
    """Refuse to sample a trajectory so long it would exhaust memory (tiny limits)."""
    count = trajectory.duration / period + 2
    need = count * dof * 8 * 12           # q, q̇, q̈, torques and temporaries
    if count > MAX_SAMPLES or need > available_memory() // 2:
        raise ConfigError(f"the trajectory lasts {trajectory.duration:.4g} s, {count:.3g} samples at "
                          f"{period:g} s (about {_human(need)}): are the limits far too small?")
