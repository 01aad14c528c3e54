"""topto: time-optimal path tracking learnt from measured torques (TOPTO-SARSA).

The public API is importable from here; heavy modules load on first use.
"""

from __future__ import annotations

import importlib

from topto.core.errors import ToptoError
from topto.plugins.hookspecs import hookimpl

__version__ = "0.2.0"

_LAZY = {
    "PhaseGrid": "topto.core.grid",
    "Trajectory": "topto.core.trajectory",
    "TrajectorySample": "topto.core.trajectory",
    "Measurement": "topto.core.measurement",
    "Path": "topto.core.path",
    "Plant": "topto.plants.base",
    "Learner": "topto.learners.base",
    "LearnResult": "topto.learners.base",
    "ConstraintSet": "topto.core.constraints",
    "KinematicConstraints": "topto.core.constraints",
    "PhaseProblem": "topto.core.problem",
    "build_problem": "topto.core.problem",
    "Robot": "topto.robots.robot",
    "load_robot": "topto.robots.robot",
    "RobotSpec": "topto.robots",
    "PlanConfig": "topto.app.plan",
    "plan": "topto.app.plan",
    "get_registry": "topto.plugins",
}

__all__ = ["ToptoError", "hookimpl", "__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'topto' has no attribute {name!r}")
