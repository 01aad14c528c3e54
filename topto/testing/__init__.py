"""``topto.testing``: the contract every plant, learner and path must keep, as checks.

A plugin author calls the checks directly::

    from topto.testing import check_plant, check_learner, check_path

    check_plant(MyPlant(robot, seed=0), factory=lambda: MyPlant(robot, seed=0))
    check_learner(MyLearner)                  # a factory: MyLearner(seed=…, max_episodes=…)
    check_path(my_path, robot=robot)

or subclasses the pytest base classes in :mod:`topto.testing.suites`
(``PlantContract``, ``LearnerContract``, ``PathContract``) and supplies one fixture.
A check that fails raises :class:`ContractError` (an ``AssertionError``) naming the
rule that was broken, so a failing test says what to fix.

topto's own test suite runs these checks over every registered plant, learner and
path (``tests/test_conformance.py``).
"""

from __future__ import annotations

import json
import math
import os
import tempfile

import numpy as np

from topto.core.errors import ToptoError
from topto.core.measurement import Measurement

__all__ = ["ContractError", "check_plant", "check_learner", "check_path", "small_problem",
           "demo_trajectory", "LEARNER_STATUSES"]

#: Statuses a learner may report.
LEARNER_STATUSES = ("converged", "episode-cap", "stalled", "solved")


class ContractError(AssertionError):
    """A plugin broke topto's contract; the message names the rule."""


def _require(condition, rule: str) -> None:
    if not condition:
        raise ContractError(rule)


# Fixtures a check needs ---------------------------------------------------------------
def small_problem(n: int = 80, m: int = 100):
    """A small learning problem: a 3-joint spline whose q' changes sign, kinematic limits.

    Returns ``(problem, path)``; ``n × m`` grid (default 80×100, solved by dp in ms).
    """
    from topto.core.constraints import KinematicConstraints
    from topto.core.problem import build_problem
    from topto.paths.spline import SplinePath

    s = np.linspace(0.0, 1.0, 21)
    q = np.column_stack([0.8 * np.sin(2.5 * s), 0.5 * (s - 0.4) ** 2, 0.3 * s])
    path = SplinePath(s, q, ["a", "b", "c"], name="contract")
    constraints = KinematicConstraints(path, [2.0, 1.5, 1.0], [8.0, 6.0, 5.0])
    return build_problem(constraints, n, m), path


def _check_moving_start(plant, trajectory, period: float, gap, tracking_tolerance: float) -> None:
    """``trajectory`` started and ended at the speed of its second and second-to-last columns: the
    plant's measured velocity over its first period is the reference's (within a quarter of it;
    an arm started at rest covers about half the first period's distance)."""
    from topto.core.trajectory import Trajectory

    sd = np.asarray(trajectory.sd, float).copy()
    sd[0], sd[-1] = sd[1], sd[-2]
    moving = Trajectory(trajectory.path, trajectory.s, sd)
    measured = plant.execute(moving)
    _check_measurement(measured, moving, period, gap, tracking_tolerance)
    reference = moving.at(measured.t[:2])
    wanted = (reference.q[1] - reference.q[0]) / (measured.t[1] - measured.t[0])
    got = (measured.q[1] - measured.q[0]) / (measured.t[1] - measured.t[0])
    worst = float(np.max(np.abs(got - wanted) - 0.25 * np.abs(wanted)))
    _require(worst <= 1e-3, "a plant with moving_ends starts the arm at the trajectory's first velocity "
                            f"(measured over the first period, off by up to {worst + 1e-3:.3g} rad/s beyond a quarter)")


def demo_trajectory(robot, *, amplitude: float = 0.05, speed: float = 0.3):
    """A short, safe, grid-optimal trajectory for ``robot`` (a :class:`~topto.robots.robot.Robot`).

    A joint-space spline through the middle of each joint's range, ± ``amplitude`` of
    the range, timed by dp under ``speed`` × the velocity limits and gentle
    accelerations (the robot's own, scaled by ``speed``, or 5 rad/s²). About 0.2–0.5 s.
    """
    from topto.core.constraints import KinematicConstraints
    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner
    from topto.paths.spline import SplinePath

    lo = np.where(np.isfinite(robot.position_lower), robot.position_lower, -1.0)
    hi = np.where(np.isfinite(robot.position_upper), robot.position_upper, 1.0)
    mid, span = 0.5 * (lo + hi), hi - lo
    waypoints = np.array([mid - amplitude * span, mid + 0.5 * amplitude * span, mid + amplitude * span])
    path = SplinePath([0.0, 0.5, 1.0], waypoints, robot.joint_names, name="contract")
    spec_acc = getattr(robot.spec, "acceleration", None) if robot.spec is not None else None
    acc = speed * np.asarray(spec_acc, float) if spec_acc is not None else np.full(robot.dof, 5.0)
    problem = build_problem(KinematicConstraints(path, speed * robot.velocity, acc), 30, 400)
    return DPLearner().learn(problem).trajectory(problem, path)


# Plants ----------------------------------------------------------------------------------
def check_plant(plant, trajectory=None, *, factory=None, robot=None, tracking_tolerance: float = 0.05,
                torque_tolerance: float | None = 0.5):
    """Check ``plant`` keeps the :class:`~topto.plants.base.Plant` contract; close it at the end.

    Args:
        plant: The plant under test.
        trajectory: What to execute (default: :func:`demo_trajectory` of ``robot``).
        factory: Zero-argument callable making a fresh plant configured like ``plant``
            (same seed): enables the seeded-determinism check.
        robot: The robot (default: ``plant.robot``), for the default trajectory and the
            torque check.
        tracking_tolerance: Largest |q_measured − q_reference| allowed [rad].
        torque_tolerance: Largest relative difference ‖τ − τ_model‖ / ‖τ_model‖ over the
            run between the measured torques and the robot's nominal inverse dynamics
            along the reference (None: not checked; a plant with a large mismatch may
            need more). Catches zero, reversed or mis-scaled torques.

    Checks: ``name`` and ``control_period``; ``execute`` returns a
    :class:`~topto.core.measurement.Measurement` whose arrays are float64 of shapes
    ``(K,)``, ``(K, dof)``, with strictly increasing times that cover the trajectory
    the way ``topto plan`` requires (from within one period of 0 to its end, no gap
    over ``plant.max_sample_gap``), finite positions near the reference and torques
    near the model's; ``describe()`` is JSON-ready;
    ``save_model`` returns files that exist; the same seed repeats the same
    measurement; a trajectory with the wrong number of joints is refused with a
    ToptoError; ``close()`` may be called twice, and a closed plant refuses to run.
    A plant that declares ``moving_ends`` runs the trajectory started and ended at speed
    with the arm moving at the reference's velocity from its first sample.
    """
    robot = robot if robot is not None else getattr(plant, "robot", None)
    if trajectory is None:
        _require(robot is not None, "check_plant needs a trajectory or a robot (plant.robot)")
        trajectory = demo_trajectory(robot)
    try:
        _require(isinstance(getattr(plant, "name", None), str) and plant.name, "plant.name is a non-empty str")
        period = getattr(plant, "control_period", None)
        _require(isinstance(period, float) and 0 < period <= 1.0,
                 f"plant.control_period is a float in (0, 1] s, got {period!r}")
        first = plant.execute(trajectory)
        gap = getattr(plant, "max_sample_gap", None)
        _check_measurement(first, trajectory, period, gap, tracking_tolerance)
        if torque_tolerance is not None and robot is not None:
            model = robot.inverse_dynamics(*_reference(trajectory, first.t))
            error = float(np.linalg.norm(first.tau - model) / max(np.linalg.norm(model), 1e-12))
            _require(error <= torque_tolerance,
                     f"measured torques follow the robot's model (relative difference {error:.3g}, "
                     f"allowed {torque_tolerance:g})")
        description = plant.describe()
        _require(isinstance(description, dict) and description.get("name") == plant.name,
                 "plant.describe() returns a dict whose 'name' is plant.name")
        _json_ready(description, "plant.describe()")
        with tempfile.TemporaryDirectory(prefix="topto-contract-") as folder:
            files = plant.save_model(folder)
            _require(isinstance(files, list) and all(os.path.isfile(f) for f in files),
                     "plant.save_model(dir) returns a list of files it wrote")
        _check_wrong_dof_refused(plant, trajectory)
        if getattr(plant, "moving_ends", False):
            _check_moving_start(plant, trajectory, period, gap, tracking_tolerance)
        if factory is not None:
            with factory() as a, factory() as b:
                ma, mb = a.execute(trajectory), b.execute(trajectory)
            _require(np.array_equal(ma.t, mb.t) and np.array_equal(ma.tau, mb.tau)
                     and np.array_equal(ma.q, mb.q),
                     "two plants made alike (same seed) measure the same samples")
    finally:
        plant.close()
    plant.close()                     # idempotent
    try:
        plant.execute(trajectory)
    except ToptoError:
        pass
    else:
        raise ContractError("a closed plant refuses to execute (raises a ToptoError)")


def _reference(trajectory, t):
    ref = trajectory.at(np.clip(t, 0.0, trajectory.duration))
    return ref.q, ref.qd, ref.qdd


def _check_measurement(m, trajectory, period: float, max_gap, tolerance: float) -> None:
    _require(isinstance(m, Measurement), "plant.execute returns a topto.core.measurement.Measurement")
    dof = trajectory.path.dof
    for name, array, shape in (("t", m.t, (m.t.size,)), ("q", m.q, (m.t.size, dof)),
                               ("tau", m.tau, (m.t.size, dof))):
        _require(array.dtype == np.float64 and array.shape == shape,
                 f"measurement.{name} is float64 of shape {shape}, got {array.dtype} {array.shape}")
    _require(np.all(np.diff(m.t) > 0), "measurement times strictly increase")
    problem = m.coverage_problem(trajectory.duration, period, max_gap)
    _require(problem is None, f"the samples cover the trajectory as topto plan requires ({problem})")
    _require(np.all(np.isfinite(m.q)) and np.all(np.isfinite(m.tau)), "measured q and tau are finite")
    worst = float(np.max(np.abs(m.q - _reference(trajectory, m.t)[0])))
    _require(worst <= tolerance, f"measured positions stay within {tolerance:g} rad of the reference "
                                 f"(worst {worst:.3g} rad)")
    _json_ready(m.info, "measurement.info")


def _check_wrong_dof_refused(plant, trajectory) -> None:
    from topto.core.trajectory import Trajectory
    from topto.paths.spline import SplinePath

    dof = trajectory.path.dof + 1
    q = np.zeros((3, dof))
    q[:, 0] = [0.0, 0.01, 0.02]
    path = SplinePath([0.0, 0.5, 1.0], q, [f"extra{k}" for k in range(dof)])
    wrong = Trajectory(path, trajectory.s, trajectory.sd)
    try:
        plant.execute(wrong)
    except ToptoError:
        return
    except Exception as exc:
        raise ContractError(f"a trajectory with the wrong number of joints is refused with a ToptoError, "
                            f"not {type(exc).__name__}") from None
    raise ContractError("a trajectory with the wrong number of joints is refused with a ToptoError")


# Learners --------------------------------------------------------------------------------
def check_learner(factory, *, tolerance: float = 0.05, seed: int = 3, max_episodes: int = 200_000,
                  problem=None):
    """Check a learner factory keeps the :class:`~topto.learners.base.Learner` contract.

    Args:
        factory: What is registered: ``factory(**params)`` → Learner; ``seed`` and
            ``max_episodes`` are passed when it accepts them.
        tolerance: How far above the grid optimum (dp's T) the result may be, relative.
        seed, max_episodes: Passed to the factory.
        problem: ``(problem, path)`` to learn on (default: :func:`small_problem`).

    Checks: the result's path starts and ends at rest, every step is an allowed
    action into a feasible state, its T is the path's time on the grid and within
    ``tolerance`` of dp's; the status is one of :data:`LEARNER_STATUSES`; the same
    seed gives the same path; ``params()`` is JSON-ready; continuing from the result's
    ``state`` after a state of its path is marked gives a path that avoids it, and
    continuing from that state encoded and decoded (``Learner.encode_state``, when
    it can encode it) gives the same path.
    """
    from topto.learners.dp import DPLearner

    problem, path = problem if problem is not None else small_problem()
    learner = _make_learner(factory, seed, max_episodes)
    result = learner.learn(problem)
    _check_result(result, problem)
    best = DPLearner().learn(problem).T
    _require(result.T >= best * (1 - 1e-9), f"T = {result.T:.6g} s is not below the grid optimum {best:.6g} s")
    _require(result.T <= best * (1 + tolerance),
             f"T = {result.T:.6g} s is within {tolerance:.1%} of the grid optimum {best:.6g} s")
    trajectory = result.trajectory(problem, path)
    _require(math.isclose(trajectory.duration, result.T, rel_tol=1e-9),
             "the trajectory built from the result lasts its T")
    again = _make_learner(factory, seed, max_episodes).learn(problem)
    _require(np.array_equal(again.path, result.path), "the same seed gives the same path")
    _json_ready(learner.params(), "learner.params()")
    # Continue after marking a state of the learnt path (step 2's relearn).
    column = int(problem.grid.shape[0] // 2)
    marked = np.zeros(problem.grid.shape, bool)
    marked[column, result.path[column]] = True
    try:   # how a run directory keeps the state (Learner.encode_state): before relearning changes it
        encoded = learner.encode_state(result.state)
        encoded = {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in encoded.items()}
    except TypeError:
        encoded = None      # allowed: such a run is recorded, but cannot be resumed
    relearnt = learner.learn(problem.with_marked(marked), state=result.state)
    _check_result(relearnt, problem.with_marked(marked))
    _require(relearnt.path[column] != result.path[column], "a relearnt path avoids the state marked on it")
    if encoded is not None and result.state is not None:
        resumed = learner.learn(problem.with_marked(marked), state=learner.decode_state(encoded))
        _require(np.array_equal(resumed.path, relearnt.path) and resumed.T == relearnt.T,
                 "relearning from the state decode_state(encode_state(state)) gives what relearning from "
                 "the state itself gives")


def _make_learner(factory, seed, max_episodes):
    from topto.learners.base import Learner, learner_keywords

    # The episode cap (for a quick check) goes to learners that declare one; a plain function gets the seed.
    declared = isinstance(factory, type) and issubclass(factory, Learner)
    learner = factory(**learner_keywords(factory, seed, max_episodes if declared else None))
    _require(isinstance(learner, Learner), "the factory returns a topto.learners.base.Learner")
    _require(isinstance(learner.name, str) and learner.name, "learner.name is a non-empty str")
    return learner


def _check_result(result, problem) -> None:
    from topto.learners.base import LearnResult

    _require(isinstance(result, LearnResult), "learn returns a topto.learners.base.LearnResult")
    _require(result.status in LEARNER_STATUSES, f"status is one of {LEARNER_STATUSES}, got {result.status!r}")
    n, m = problem.grid.shape
    p = np.asarray(result.path)
    _require(p.shape == (n,) and np.issubdtype(p.dtype, np.integer),
             f"result.path is an integer array of shape ({n},)")
    _require(p[0] == 0 and p[-1] == 0, "the path starts at (0, 0) and ends at (N−1, 0)")
    lo, hi = problem.actions.lo, problem.actions.hi
    for i in range(n - 1):
        j, k = int(p[i]), int(p[i + 1])
        _require(0 <= k < m and lo[i, j] <= k <= hi[i, j],
                 f"step {i} → {i + 1} ({j} → {k}) is an allowed action")
        _require(problem.feasible[i + 1, k], f"state ({i + 1}, {k}) on the path is feasible")
    sd = problem.grid.sd[p]
    total = float(np.sum(2 * np.diff(problem.grid.s) / (sd[1:] + sd[:-1])))
    _require(math.isclose(result.T, total, rel_tol=1e-9), f"T = {result.T!r} is the path's time {total!r}")
    # The fields topto plan reports.
    number = (int, float, np.integer, np.floating)
    _require(isinstance(result.learn_s, number) and result.learn_s >= 0, "result.learn_s is a time ≥ 0 [s]")
    for name in ("episodes", "successes", "stall_resets"):
        value = getattr(result, name)
        _require(isinstance(value, (int, np.integer)) and value >= 0, f"result.{name} is an integer ≥ 0")
    for name in ("first_success_episode", "first_success_s"):
        value = getattr(result, name)
        _require(value is None or (isinstance(value, number) and value >= 0), f"result.{name} is None or ≥ 0")
    history = np.asarray(result.history)
    _require(history.ndim == 2 and history.shape[1] == 2, "result.history is an array of (episode, T) rows")


# Paths -------------------------------------------------------------------------------------
def check_path(path, *, robot=None, samples: int = 201, tolerance: float = 1e-4):
    """Check ``path`` keeps the :class:`~topto.core.path.Path` contract.

    Args:
        path: The path under test.
        robot: If given, the path's joints are the robot's and q(s) stays in its limits.
        samples: Points in [0, 1] where derivatives are compared.
        tolerance: Agreement of q', q'' with central finite differences, relative to
            the largest |q'|, |q''| (and an absolute floor of 1e-9).

    Checks: ``dof`` and ``joint_names`` agree; ``derivatives`` returns float arrays
    of shape ``(K, dof)``, finite, for 1-D ``s`` including both ends; q' against
    central finite differences of q everywhere, q'' on 99% of the samples (jumps at
    a spline's knots are allowed); ``describe()`` JSON-ready; s outside [0, 1]
    is refused with a ValueError.
    """
    from topto.core.path import Path

    _require(isinstance(path, Path), "a path is a topto.core.path.Path")
    _require(isinstance(path.dof, int) and path.dof > 0 and len(path.joint_names) == path.dof,
             "path.dof > 0 and len(path.joint_names) == path.dof")
    s = np.linspace(0.0, 1.0, samples)
    q, dq, ddq = path.derivatives(s)
    for name, array in (("q", q), ("dq", dq), ("ddq", ddq)):
        array = np.asarray(array)
        _require(array.shape == (samples, path.dof) and np.issubdtype(array.dtype, np.floating),
                 f"derivatives(s).{name} is a float array of shape (len(s), dof)")
        _require(np.all(np.isfinite(array)), f"derivatives(s).{name} is finite on [0, 1]")
    # Central differences; steps balance truncation against rounding (|q| ~ 1 rad).
    inner = np.linspace(1e-3, 1 - 1e-3, samples)
    _, dq_in, ddq_in = path.derivatives(inner)
    h1, h2 = 1e-6, 1e-4
    dq_fd = (path.q(inner + h1) - path.q(inner - h1)) / (2 * h1)
    ddq_fd = (path.q(inner + h2) - 2 * path.q(inner) + path.q(inner - h2)) / h2 ** 2
    size = max(float(np.max(np.abs(q))), 1.0)
    for name, exact, approx, noise in (("q'", dq_in, dq_fd, 1e-8 * size), ("q''", ddq_in, ddq_fd, 1e-6 * size)):
        scale = float(np.max(np.abs(exact)))
        # A spline of degree 2 has jumps in q'' at its knots: judge q'' by all but the
        # worst 1% of the samples (those next to a knot), q' by its worst.
        diff = np.abs(exact - approx).max(axis=1)
        error = float(diff.max() if name == "q'" else np.quantile(diff, 0.99))
        _require(error <= tolerance * scale + noise,
                 f"{name} agrees with finite differences of q (error {error:.3g}, scale {scale:.3g})")
    _json_ready(path.describe(), "path.describe()")
    for bad in (-0.1, 1.1):
        try:
            path.derivatives(np.array([bad]))
        except ValueError:
            continue
        raise ContractError(f"derivatives refuses s = {bad} (outside [0, 1]) with a ValueError")
    if robot is not None:
        _require(tuple(path.joint_names) == tuple(robot.joint_names),
                 "the path's joints are the robot's, in its order")
        lo, hi = robot.position_lower - 1e-9, robot.position_upper + 1e-9
        _require(np.all((q >= lo) & (q <= hi)), "q(s) stays inside the robot's joint position limits")


def _json_ready(value, what: str) -> None:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ContractError(f"{what} is JSON-ready ({exc})") from None


def __getattr__(name):     # the pytest base classes, without importing pytest for the checks
    if name in ("PlantContract", "LearnerContract", "PathContract"):
        from topto.testing import suites

        return getattr(suites, name)
    raise AttributeError(f"module 'topto.testing' has no attribute {name!r}")
