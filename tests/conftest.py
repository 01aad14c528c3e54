"""Shared fixtures: the bundled arm, the paper's paths and their grid problems."""

from __future__ import annotations

import os

# Our tests see the built-in plugins only; plugin discovery is tested explicitly.
os.environ.setdefault("TOPTO_DISABLE_PLUGIN_AUTOLOAD", "1")

import numpy as np
import pytest

from topto.core.constraints import KinematicConstraints
from topto.core.problem import build_problem
from topto.paths.spline import SplinePath
from topto.robots import PAPER_ACCELERATION


def pytest_collection_modifyitems(config, items):
    """Leave the slow end-to-end tests out of a run that names no marker (``-m``) and no test by
    its id: ``-m slow`` runs them (CI does, .ci/run), ``-m ""`` runs everything."""
    # -m given at all (even -m ""), or a test named by its id: the user chose.
    if any(str(arg).startswith("-m") for arg in config.invocation_params.args) or \
            any("::" in arg for arg in config.args):
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]


@pytest.fixture(scope="session")
def robot():
    from topto.robots.robot import load_robot

    return load_robot("topto6")


@pytest.fixture(scope="session")
def line_path(robot):
    from topto.paths.cartesian import line

    return line(robot)


@pytest.fixture(scope="session")
def cosine_path(robot):
    from topto.paths.cartesian import cosine

    return cosine(robot)


def paper_constraints(robot, path):
    return KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION)


@pytest.fixture(scope="session")
def line_problem(robot, line_path):
    return build_problem(paper_constraints(robot, line_path), 350, 500)


@pytest.fixture(scope="session")
def cosine_problem(robot, cosine_path):
    return build_problem(paper_constraints(robot, cosine_path), 550, 500)


@pytest.fixture(scope="session")
def small_path():
    """A 3-joint spline path with q' changing sign and a joint at rest (q' = 0)."""
    s = np.linspace(0.0, 1.0, 41)
    q = np.column_stack([0.8 * np.sin(2.5 * s), 0.5 * (s - 0.4) ** 2, np.zeros_like(s)])
    return SplinePath(s, q, ["a", "b", "c"], name="small")


@pytest.fixture(scope="session")
def small_constraints(small_path):
    return KinematicConstraints(small_path, [2.0, 2.0, 2.0], [10.0, 8.0, 5.0])


@pytest.fixture(scope="session")
def small_problem(small_constraints):
    return build_problem(small_constraints, 60, 40)


def one_line_error(result, *fragments, status: int | None = 2) -> str:
    """A command's answer to bad input: exit ``status`` (None: any non-zero), one line
    ``topto: error: …`` on stderr holding every fragment, no traceback; returns the line.
    ``result`` is typer's CliRunner result or a process with ``exit_code``, ``stderr``, ``output``."""
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    if status is None:
        assert result.exit_code != 0, result.output
    else:
        assert result.exit_code == status, (result.exit_code, result.output)
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("topto: error: "), lines[0]
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]
