"""pytest base classes for plugin authors: subclass one, supply its fixture, run pytest.

::

    import pytest
    from topto.robots.robot import load_robot
    from topto.testing import PlantContract

    class TestMyPlant(PlantContract):
        @pytest.fixture
        def make_plant(self):
            robot = load_robot("topto6")
            return lambda: MyPlant(robot, seed=0)     # a fresh, identically seeded plant per call

Each class runs the matching check of :mod:`topto.testing`; override the optional
fixtures (``trajectory``, ``deterministic``, ``torque_tolerance``, ``learner_tolerance``,
``robot``) where the defaults do not fit.
"""

from __future__ import annotations

import pytest

from topto.testing import check_learner, check_path, check_plant

__all__ = ["PlantContract", "LearnerContract", "PathContract"]


class PlantContract:
    """Fixture to supply: ``make_plant`` — a zero-argument callable returning a new plant."""

    @pytest.fixture
    def trajectory(self):
        """What the plant executes (None: a short safe move for ``plant.robot``)."""
        return None

    @pytest.fixture
    def deterministic(self) -> bool:
        """False for a plant whose measurements cannot repeat (a real robot's noise)."""
        return True

    @pytest.fixture
    def torque_tolerance(self):
        """Allowed relative difference from the robot's nominal torques (None: unchecked)."""
        return 0.5

    def test_plant_keeps_the_contract(self, make_plant, trajectory, deterministic, torque_tolerance):
        check_plant(make_plant(), trajectory, factory=make_plant if deterministic else None,
                    torque_tolerance=torque_tolerance)


class LearnerContract:
    """Fixture to supply: ``learner_factory`` — what you register (``factory(**params)``)."""

    @pytest.fixture
    def learner_tolerance(self) -> float:
        """How far above the grid optimum the learnt T may be (relative)."""
        return 0.05

    def test_learner_keeps_the_contract(self, learner_factory, learner_tolerance):
        check_learner(learner_factory, tolerance=learner_tolerance)


class PathContract:
    """Fixture to supply: ``path`` — the path under test."""

    @pytest.fixture
    def robot(self):
        """The robot the path is for (None: no limit check)."""
        return None

    def test_path_keeps_the_contract(self, path, robot):
        check_path(path, robot=robot)
