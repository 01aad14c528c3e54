"""The closed loop fitted from the runs (servo gains, coupled inertia) and the smoothed time law."""

from __future__ import annotations

import os

import numpy as np
import pytest

from topto.core.constraints import KinematicConstraints
from topto.core.errors import ConfigError
from topto.core.topp import kinematic_excess, row_excess, smoothed, time_optimal
from topto.core.trajectory import Trajectory
from topto.plants.mujoco_plant import MujocoPlant
from topto.plants.pinocchio_plant import PinocchioPlant
from topto.robots import PAPER_ACCELERATION
from topto.updates.closed_loop import ClosedLoop
from topto.updates.torque_map import LOOP_KNOTS, Samples, TorqueMapUpdate

PAPER_TORQUE = np.array([104.0, 103.0, 35.0, 8.0, 6.5, 6.5])
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class _Run:
    """What the fits read of a run: its trajectory and what the plant measured."""

    def __init__(self, plant, trajectory, verification=False):
        self.trajectory, self.measurement = trajectory, plant.execute(trajectory)
        self.verification = verification


@pytest.fixture(scope="module")
def payload(robot, cosine_path):
    """MuJoCo under an unmodelled 3 kg payload; one run of the kinematic optimum on the cosine path."""
    plant = MujocoPlant(robot, mismatch="payload", torque_limit=PAPER_TORQUE)
    kinematic = KinematicConstraints(cosine_path, robot.velocity, PAPER_ACCELERATION)
    first = time_optimal(kinematic, cosine_path)
    return plant, kinematic, _Run(plant, first)


def test_one_run_identifies_the_servo_of_the_joints_it_moved_off_their_reference(robot, cosine_path, payload):
    plant, _, run = payload
    loop = ClosedLoop.fit(Samples.of([run]), cosine_path, PAPER_TORQUE, knots=LOOP_KNOTS)
    assert loop is not None
    # The elbow and the wrists track with errors the gains are told from; joints 1, 2, 6 within noise.
    assert loop.active[2:5].all()
    kp, kd = plant.gains(run.trajectory.at(np.zeros(1)).q[0])
    assert np.allclose(loop.kp[2:5], kp[2:5], rtol=0.05), (loop.kp, kp)
    assert np.allclose(loop.kd[2:5], kd[2:5], rtol=0.1), (loop.kd, kd)


def test_the_loop_predicts_another_plans_transients_where_the_map_alone_cannot(robot, cosine_path, payload):
    """Fitted on two runs at two speeds, it predicts the torque a third, smoothed plan measures."""
    plant, kinematic, run = payload
    runs = [run, _Run(plant, Trajectory_scaled(run.trajectory, 0.7))]
    loop = ClosedLoop.fit(Samples.of(runs), cosine_path, PAPER_TORQUE, knots=LOOP_KNOTS)
    plan = smoothed(Trajectory_scaled(run.trajectory, 0.85), 0.02)
    measured = plant.execute(plan)
    ref = plan.at(measured.t)
    need = loop.need.predict(ref.s, ref.sd, ref.sdd)[0]
    _, _, transient = loop.transients(plan, plant.control_period)
    k = min(measured.t.size, transient.shape[0])
    peak = np.abs(measured.tau[:k]).max(axis=0) / PAPER_TORQUE
    with_loop = np.abs(need[:k] + transient[:k]).max(axis=0) / PAPER_TORQUE
    map_alone = np.abs(need[:k]).max(axis=0) / PAPER_TORQUE
    # Joints 3 and 5 (the elbow and the payload's wrist): the map alone misses their transients.
    for j in (2, 4):
        assert abs(with_loop[j] - peak[j]) < 0.08, (j, with_loop, peak)      # measured: 0.015, 0.054
        assert abs(map_alone[j] - peak[j]) > 2 * abs(with_loop[j] - peak[j]), (j, map_alone, with_loop, peak)


def Trajectory_scaled(trajectory, factor):
    """``trajectory`` run ``factor`` times as fast (ṡ × factor)."""
    from topto.core.trajectory import Trajectory

    return Trajectory(trajectory.path, trajectory.s, trajectory.sd * factor)


def test_a_plant_that_tracks_exactly_has_no_closed_loop_to_fit(robot, line_path):
    plant = PinocchioPlant(robot, mismatch="payload", torque_limit=PAPER_TORQUE)
    law = time_optimal(KinematicConstraints(line_path, robot.velocity, PAPER_ACCELERATION), line_path)
    assert ClosedLoop.fit(Samples.of([_Run(plant, Trajectory_scaled(law, 0.7))]), line_path, PAPER_TORQUE) is None


def test_the_smoothed_law_ramps_every_step_of_sdd_and_keeps_the_rows(robot, cosine_path):
    kinematic = KinematicConstraints(cosine_path, robot.velocity, PAPER_ACCELERATION)
    law = time_optimal(kinematic, cosine_path)
    smooth = time_optimal(kinematic, cosine_path, smooth=0.02)
    assert row_excess(kinematic, smooth) <= 1.0 and kinematic_excess(kinematic, smooth).max() <= 1.0
    assert law.duration < smooth.duration <= law.duration + 0.02 * 1.25      # about its window in T
    # |Δs̈| between 1 ms samples: a step of the time-optimal law, a ramp of the smoothed one.
    jump = np.abs(np.diff(law.sample(1e-3).sdd)).max()
    ramp = np.abs(np.diff(smooth.sample(1e-3).sdd)).max()
    assert ramp < jump / 5, (ramp, jump)
    assert smoothed(law, 0.0) is law


def test_bad_smoothing_options_are_one_line():
    with pytest.raises(ConfigError, match="smooth"):
        TorqueMapUpdate(smooth=-0.1)
    with pytest.raises(ConfigError, match="transients must be true or false"):
        TorqueMapUpdate(transients="yes")


def test_the_fitted_inertia_is_symmetric_and_near_the_arms_own(robot, cosine_path, payload):
    """One run: every joint's error follows the same steps of s̈, so each row alone mixes up its
    entries; fitted over all rows, symmetric and tied to the map's a = M q′, they come near the
    plant's inertia (its perturbed model's, rotor included)."""
    import pinocchio

    plant, _, run = payload
    loop = ClosedLoop.fit(Samples.of([run]), cosine_path, PAPER_TORQUE, knots=LOOP_KNOTS)
    assert loop is not None and loop.active[2:5].all()
    model = plant.true_dynamics()["model"]
    data = model.createData()
    idx = np.flatnonzero(loop.active)
    for s in (0.25, 0.5, 0.75):
        fitted = loop.mass(np.array([s]))[0]
        true = pinocchio.crba(model, data, cosine_path.q(np.array([s]))[0])
        true = 0.5 * (true + true.T)[np.ix_(idx, idx)]
        assert np.allclose(fitted, fitted.T)
        scale = np.sqrt(np.outer(np.diag(true), np.diag(true)))
        error = np.abs(fitted - true) / scale
        assert error.max() < 0.5, (s, np.round(error, 2))


def test_each_plan_keeps_what_the_loop_missed_on_the_last_plan_before_it_ran(robot, cosine_path, payload):
    """The loop fitted before a plan predicted its torques; what its runs (verifications included)
    measured otherwise is kept as margin for the next plan. Nothing before a second plan has run."""
    from topto.updates.base import UpdateContext
    from topto.updates.torque_map import MARGIN_POINTS

    plant, _, run = payload
    update = TorqueMapUpdate()
    update.prepare(UpdateContext(robot, cosine_path, robot.velocity, PAPER_ACCELERATION, PAPER_TORQUE))
    slower = Trajectory_scaled(run.trajectory, 0.7)
    runs = [run, _Run(plant, slower), _Run(plant, slower, verification=True)]
    s = np.linspace(0.0, 1.0, MARGIN_POINTS)
    nothing = (np.zeros((s.size, 6)), np.zeros((s.size, 6)))
    period = plant.control_period
    first = update._missed_ahead(runs[:1], s, nothing, period)
    assert not first[0].any() and not first[1].any()
    before = update._loop(runs[:1])
    for newest in (runs[:2], runs):
        up, down = update._missed_ahead(newest, s, nothing, period)
        expected = update._unexplained(before, newest[1:], s, nothing, period)
        assert np.array_equal(up, expected[0]) and np.array_equal(down, expected[1])
    # What the one-run loop missed at 0.7 of its speed, along the path (median over s): one run
    # cannot tell the speed terms apart, 15% of the elbow's limit measured.
    along = np.median(np.maximum(up[:, 2], down[:, 2])) / PAPER_TORQUE[2]
    assert 0.02 < along < 0.3, along


def test_after_a_clean_run_the_next_plan_moves_towards_a_faster_one_as_far_as_its_own_samples_allow(
        robot, cosine_path):
    """The plan after a clean run re-solved with its margins at its own states only grows them;
    the step from the clean run towards the plan solved with the clean run's margins, checked
    sample by sample, is 5-25% faster here (0.80 measured), and it runs clean within every
    kinematic row."""
    from topto.updates.base import UpdateContext

    plant = MujocoPlant(robot, mismatch="default", torque_limit=PAPER_TORQUE)
    kinematic = KinematicConstraints(cosine_path, robot.velocity, PAPER_ACCELERATION)
    update = TorqueMapUpdate()
    update.prepare(UpdateContext(robot, cosine_path, robot.velocity, PAPER_ACCELERATION, PAPER_TORQUE))
    runs = [_Run(plant, time_optimal(kinematic, cosine_path))]
    runs.append(_Run(plant, update._rows_and_plan(runs)[1]))
    clean = runs[-1]
    assert np.abs(clean.measurement.tau / PAPER_TORQUE).max() < 1.0
    towards = update._towards(update._evidence(runs), clean.trajectory)
    assert towards is not None
    constraints, plan = towards
    assert constraints.time_law(cosine_path) is plan
    assert 0.75 < plan.duration / clean.trajectory.duration < 0.95, (plan.duration, clean.trajectory.duration)
    assert row_excess(kinematic, plan) <= 1.0 and kinematic_excess(kinematic, plan).max(initial=0.0) <= 1.0
    peak = np.abs(plant.execute(plan).tau / PAPER_TORQUE).max()
    assert peak < 1.0, peak


def test_two_laws_columns_merge_without_a_segment_of_rounding_length():
    """A 351-column grid and the 2001 points share points that differ in the last bit: merged,
    they are one column (a segment 1e-16 long has an s̈ of rounding noise, up to 3.6× a limit)."""
    from topto.updates.torque_map import _common_columns

    for size in (301, 351, 551):
        columns = _common_columns(np.linspace(0.0, 1.0, size), np.linspace(0.0, 1.0, 2001))
        assert columns[0] == 0.0 and columns[-1] == 1.0
        assert np.diff(columns).min() > 1e-9, size
        assert np.union1d(np.linspace(0.0, 1.0, size), np.linspace(0.0, 1.0, 2001)).size > columns.size


def test_the_fit_follows_friction_through_a_joints_reversal(robot, monkeypatch):
    """MuJoCo under ``default``, pick-and-place: the elbow reverses at s = 0.5 and its friction
    turns over in the ~15 ms before. With the sign of q̇ alone the loop fitted to two runs missed
    0.082 of the limit there; with the reversal's shapes, 0.020."""
    import topto.updates.torque_fit as torque_fit
    from topto.paths.joint_file import joint_path

    path = joint_path(robot, os.path.join(ROOT, "examples", "paths", "topto6_pick_place.csv"))
    plant = MujocoPlant(robot, mismatch="default", torque_limit=PAPER_TORQUE)
    first = time_optimal(KinematicConstraints(path, robot.velocity, PAPER_ACCELERATION), path)
    runs = [_Run(plant, first), _Run(plant, Trajectory_scaled(first, 0.85))]
    samples = Samples.of(runs)

    def missed_at_the_reversal() -> float:
        loop = ClosedLoop.fit(samples, path, PAPER_TORQUE, knots=LOOP_KNOTS)
        assert loop is not None
        worst = 0.0
        for run in runs:
            m = run.measurement
            t, _, r = loop.transients(run.trajectory, plant.control_period)
            ref = run.trajectory.at(m.t)
            k = min(m.t.size, t.size)
            expected = loop.need.predict(ref.s, ref.sd, ref.sdd, spread=False)[0][:k] + r[:k]
            near = np.abs(ref.s[:k] - 0.5) < 0.02
            worst = max(worst, float(np.abs(m.tau[:k, 2] - expected[:, 2])[near].max()) / PAPER_TORQUE[2])
        return worst

    with_shapes = missed_at_the_reversal()
    monkeypatch.setattr(torque_fit, "COULOMB_SHAPES", ())
    sign_alone = missed_at_the_reversal()
    assert sign_alone > 0.06, sign_alone
    assert with_shapes < 0.5 * sign_alone, (with_shapes, sign_alone)


def test_the_envelope_of_two_laws_is_the_faster_one_and_keeps_every_kinematic_row(robot, cosine_path):
    """Where two feasible laws cross, a column is put in: between columns the envelope is one
    law or the other, so it holds every row both hold (checked between the samples too)."""
    from topto.updates.torque_map import _common_columns, _upper_envelope

    kinematic = KinematicConstraints(cosine_path, robot.velocity, PAPER_ACCELERATION)

    def halved(joint: int, points: int):
        """The kinematic optimum at half one joint's acceleration limit: slow where that joint binds."""
        limit = np.array(PAPER_ACCELERATION, dtype=float)
        limit[joint] *= 0.5
        return time_optimal(KinematicConstraints(cosine_path, robot.velocity, limit), cosine_path, points=points)

    slow, fast = halved(0, 351), halved(2, 2001)
    columns = _common_columns(slow.s, fast.s)
    slow_x, fast_x = (np.interp(columns, law.s, law.sd ** 2) for law in (slow, fast))
    ahead = fast_x - slow_x
    assert (ahead > 1e-3).any() and (ahead < -1e-3).any()         # the two cross
    merged, low, top = _upper_envelope(columns, slow_x, fast_x)
    assert merged.size > columns.size
    assert np.all(top >= low) and np.all(top >= np.interp(merged, columns, fast_x) - 1e-12)
    envelope = Trajectory(cosine_path, merged, np.sqrt(top))
    assert row_excess(kinematic, envelope) <= 1.0 + 1e-9
    assert kinematic_excess(kinematic, envelope).max(initial=0.0) <= 1.0 + 1e-9
    assert envelope.duration < min(fast.duration, slow.duration)
    # Two laws that meet at a column up to rounding get no column one ulp from it.
    c = np.linspace(0.0, 1.0, 2001)
    low_x, high_x = 100 - 40 * (c - 0.5), 100 - 200 * (c - 0.5)
    high_x[1000] += 2.8e-14
    merged, _, _ = _upper_envelope(c, low_x, high_x)
    assert np.diff(merged).min() > 1e-9


def test_the_servos_answer_to_the_stop_is_no_margin_on_the_braking_into_it(robot, cosine_path, payload):
    """The control sample at the end is at rest: the transient the loop predicts there, the
    servo's answer to the last step of s̈ (0.40 of the wrist's limit under the payload, 0.04 in
    the samples before), is checked on that sample alone, not held as margin on the motion."""
    from topto.updates.base import UpdateContext
    from topto.updates.torque_map import MARGIN_POINTS

    plant, _, run = payload
    update = TorqueMapUpdate()
    update.prepare(UpdateContext(robot, cosine_path, robot.velocity, PAPER_ACCELERATION, PAPER_TORQUE))
    loop = update._loop([run])
    assert loop is not None
    t, _, r = loop.transients(run.trajectory, plant.control_period)
    assert t[-1] >= run.trajectory.duration > t[-2]
    at_the_stop = np.abs(r[-1]) / PAPER_TORQUE
    s = np.linspace(0.0, 1.0, MARGIN_POINTS)
    nothing = (np.zeros((s.size, 6)), np.zeros((s.size, 6)))
    up, down = update._transient_margins(loop, run.trajectory, s, nothing, plant.control_period)
    last = np.maximum(up[-1], down[-1]) / PAPER_TORQUE
    assert at_the_stop[4] > 0.2, at_the_stop
    assert last[4] < 0.5 * at_the_stop[4], (last, at_the_stop)


def test_a_miss_where_a_run_was_slow_sets_margins_only_near_where_it_was_measured():
    """Each sample of a miss reaches the margin points within its own width (the s its reference
    covers in :data:`~topto.updates.torque_map.MISS_TIME`), never more than the window."""
    from topto.updates.torque_map import _window_extremes

    s = np.linspace(0.0, 1.0, 2001)
    at = np.array([0.5, 0.999])
    values = np.array([[0.2], [-0.4]])
    up, down = _window_extremes(at, values, s, 0.01, widths=np.array([0.01, 0.0006]))
    assert up[np.abs(s - 0.5) <= 0.01].min() == 0.2 and up[np.abs(s - 0.5) > 0.0101].max() == 0.0
    near = np.abs(s - 0.999) <= 0.0006
    assert down[near].min() == 0.4 and down[~near].max() == 0.0
    wide_up, wide_down = _window_extremes(at, values, s, 0.01)
    assert wide_down[np.abs(s - 0.999) <= 0.01].min() == 0.4


@pytest.mark.slow
def test_a_plan_whose_stop_is_predicted_over_a_limit_keeps_the_stops_transient_in_its_margins(robot, tmp_path):
    """A plan after a violating run is not checked sample by sample: where its sample at rest
    after the end is predicted over a limit (the cosine's first fitted plan under the 3 kg
    payload, model-free), the plan kept is solved with that sample's transient in the margins at
    the path's end, and its own stop is then predicted inside."""
    from topto.app.plan import PlanConfig, plan
    from topto.updates.base import UpdateContext

    first = plan(PlanConfig(path="cosine", plant="mujoco", mismatch="payload", max_interactions=1,
                            out=str(tmp_path / "run")))
    run = first.interactions[0]
    update = TorqueMapUpdate()
    update.prepare(UpdateContext(robot, first.path, robot.velocity, PAPER_ACCELERATION, PAPER_TORQUE))
    evidence = update._evidence([run])
    plain = update._plan_on(evidence, run)[1]
    assert update._over_at_rest(evidence, plain)
    plan_kept = update._rows_and_plan([run])[1]
    assert not update._over_at_rest(evidence, plan_kept)
    assert plan_kept.duration > plain.duration
