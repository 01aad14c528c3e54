"""The safety gate refuses a trajectory built to exceed each limit of each joint, naming the
joint, the limit, the time and the value; a trajectory just inside every limit passes."""

from __future__ import annotations

import pytest

from topto.core.safety import SafetyError, check_before_execution
from topto.robots.limits import resolve_limits
from topto.testing import demo_trajectory

KINDS = ("position", "velocity", "acceleration")


def _sample_with(sample, kind: str, joint: int, value: float, k: int):
    from topto.core.trajectory import TrajectorySample

    arrays = {"position": sample.q.copy(), "velocity": sample.qd.copy(), "acceleration": sample.qdd.copy()}
    arrays[kind][k, joint] = value
    return TrajectorySample(t=sample.t, s=sample.s, sd=sample.sd, sdd=sample.sdd, q=arrays["position"],
                            qd=arrays["velocity"], qdd=arrays["acceleration"], segment=sample.segment)


@pytest.fixture(scope="module")
def base(robot):
    return demo_trajectory(robot).sample(1e-3), resolve_limits(robot)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("joint", range(6))
def test_each_limit_of_each_joint_is_enforced(robot, base, kind, joint):
    sample, limits = base
    k = sample.t.size // 3
    bound = {"position": robot.position_upper[joint], "velocity": limits["velocity"][joint],
             "acceleration": limits["acceleration"][joint]}[kind]
    over = bound + max(1e-9, 1e-6 * abs(bound))
    with pytest.raises(SafetyError) as info:
        check_before_execution(_sample_with(sample, kind, joint, over, k), robot, limits)
    text = str(info.value)
    assert text.startswith("not sent to the plant: ") and robot.joint_names[joint] in text and kind in text
    assert f"t = {sample.t[k]:.4f} s" in text and "\n" not in text
    # And the other side: below −limit, or below the lower position limit.
    under = (robot.position_lower[joint] - max(1e-9, 1e-6 * abs(robot.position_lower[joint]))
             if kind == "position" else -over)
    with pytest.raises(SafetyError):
        check_before_execution(_sample_with(sample, kind, joint, under, k), robot, limits)
    check_before_execution(_sample_with(sample, kind, joint, bound, k), robot, limits)   # at the limit: allowed
