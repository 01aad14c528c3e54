"""The simulated plants on real MuJoCo, PyBullet and Pinocchio: agreement, tracking, saved models."""

from __future__ import annotations

import numpy as np
import pytest

from topto.learners.dp import DPLearner
from topto.plants.mismatch import PROFILES, MismatchProfile
from topto.plants.mujoco_plant import MujocoPlant
from topto.plants.pinocchio_plant import PinocchioPlant
from topto.plants.pybullet_plant import PybulletPlant

mujoco = pytest.importorskip("mujoco")
pybullet = pytest.importorskip("pybullet")

#: The simulators (servo plants); Pinocchio is the model they are compared against.
SIMULATORS = {"mujoco": MujocoPlant, "pybullet": PybulletPlant}

TORQUE = np.array([104, 103, 35, 8, 6.5, 6.5])
#: Closed-loop tracking bound under the default profile [rad] (measured ≤ 3.4 mrad).
TRACKING_BOUND_MILD = 5e-3
#: ... and with no mismatch, where only the servo's discretisation remains (measured ≤ 0.11 mrad).
TRACKING_BOUND_NONE = 5e-4


@pytest.fixture(scope="module")
def trajectories(line_problem, cosine_problem, line_path, cosine_path):
    return {name: DPLearner().learn(problem).trajectory(problem, path)
            for name, problem, path in (("line", line_problem, line_path),
                                        ("cosine", cosine_problem, cosine_path))}


@pytest.mark.parametrize("sim", SIMULATORS)
@pytest.mark.parametrize("name", ["line", "cosine"])
@pytest.mark.parametrize("profile", ["none", "default"])
def test_ideal_simulators_equal_pinocchio(robot, trajectories, sim, name, profile):
    """Same URDF, same perturbation: each simulator agrees with Pinocchio to 1e-6 of each limit.

    Under ``default`` this checks that payload, link errors, rotor inertia, friction
    and the sensor are applied identically (all draw the same noise stream).
    """
    traj = trajectories[name]
    with SIMULATORS[sim](robot, mismatch=profile, tracking="ideal", torque_limit=TORQUE) as mj, \
            PinocchioPlant(robot, mismatch=profile, torque_limit=TORQUE) as pin:
        a, b = mj.execute(traj), pin.execute(traj)
    assert np.array_equal(a.t, b.t)
    assert np.max(np.abs(a.tau - b.tau) / TORQUE) < 1e-6
    if profile == "none":     # and equal to the nominal model's RNEA
        ref = traj.sample(1e-3)
        rnea = robot.inverse_dynamics(ref.q, ref.qd, ref.qdd)
        assert np.max(np.abs(a.tau - rnea) / TORQUE) < 1e-6


@pytest.mark.parametrize("sim", SIMULATORS)
@pytest.mark.parametrize("name", ["line", "cosine"])
def test_closed_loop_tracks_within_the_stated_bound(robot, trajectories, sim, name):
    traj = trajectories[name]
    with SIMULATORS[sim](robot, mismatch="mild", torque_limit=TORQUE) as plant:
        m = plant.execute(traj)
    ref = traj.sample(1e-3)
    error = np.abs(ref.q - m.q)
    assert error.max() < TRACKING_BOUND_MILD
    assert np.allclose(m.info["tracking_error_max"], error.max(axis=0))
    assert np.allclose(m.info["tracking_error_rms"], np.sqrt(np.mean(error ** 2, axis=0)))
    with SIMULATORS[sim](robot, mismatch="none", torque_limit=TORQUE) as plant:
        exact = plant.execute(traj)
    assert np.max(np.abs(ref.q - exact.q)) < TRACKING_BOUND_NONE
    # With no mismatch the servo's torques stay close to the model's (within 10% of the limit).
    rnea = robot.inverse_dynamics(ref.q, ref.qd, ref.qdd)
    assert np.max(np.abs(exact.tau - rnea) / TORQUE) < 0.1


def test_closed_loop_simulators_agree_without_mismatch(robot, trajectories):
    """MuJoCo (implicitfast, no damping) and PyBullet both step semi-implicit Euler at 0.25 ms:
    on the nominal model the two servo runs agree sample for sample."""
    traj = trajectories["cosine"]
    runs = []
    for plant_class in SIMULATORS.values():
        with plant_class(robot, mismatch="none", torque_limit=TORQUE) as plant:
            runs.append(plant.execute(traj))
    assert np.max(np.abs(runs[0].q - runs[1].q)) < 1e-9
    assert np.max(np.abs(runs[0].tau - runs[1].tau) / TORQUE) < 1e-6


@pytest.mark.parametrize("sim", SIMULATORS)
def test_mild_mismatch_moves_the_peaks_by_5_to_25_percent(robot, trajectories, sim):
    """The documented gap of `mild`: on joint 3 the measured peak differs from the nominal
    model's by 5–25%."""
    for traj in trajectories.values():
        ref = traj.sample(1e-3)
        nominal = np.abs(robot.inverse_dynamics(ref.q, ref.qd, ref.qdd)).max(axis=0)
        with SIMULATORS[sim](robot, mismatch="mild", torque_limit=TORQUE) as plant:
            measured = np.abs(plant.execute(traj).tau).max(axis=0)
        gap = abs(measured[2] - nominal[2]) / nominal[2]
        assert 0.05 <= gap <= 0.25, gap


@pytest.mark.parametrize("sim", SIMULATORS)
def test_seeded_plants_repeat_and_runs_draw_fresh_noise(robot, trajectories, sim):
    traj = trajectories["line"]
    plant_class = SIMULATORS[sim]
    with plant_class(robot, mismatch="default", seed=3) as a, plant_class(robot, mismatch="default", seed=3) as b:
        first_a, first_b = a.execute(traj), b.execute(traj)
        second_a = a.execute(traj)
    assert np.array_equal(first_a.tau, first_b.tau)
    assert not np.array_equal(first_a.tau, second_a.tau)        # a new noise stream per run


def test_saved_mjcf_is_the_simulated_model(robot, trajectories, tmp_path):
    """The run directory's MJCF loads in MuJoCo alone and gives the plant's torques."""
    traj = trajectories["cosine"]
    with MujocoPlant(robot, mismatch="default", tracking="ideal") as plant:
        (xml,) = plant.save_model(str(tmp_path))
        model = mujoco.MjModel.from_xml_path(xml)
        payload = PROFILES["default"].payload
        assert model.nu == robot.dof and model.body("topto_payload").mass[0] == pytest.approx(payload)
        ref = traj.sample(1e-3)
        data = mujoco.MjData(model)
        model.dof_frictionloss[:] = 0.0
        k = ref.t.size // 2
        data.qpos[:], data.qvel[:], data.qacc[:] = ref.q[k], ref.qd[k], ref.qdd[k]
        mujoco.mj_inverse(model, data)
        expected = data.qfrc_inverse + plant.perturbation.coulomb * np.sign(ref.qd[k])
        assert np.allclose(plant._inverse(ref)[k], expected, atol=1e-9)


def test_saved_urdf_is_what_pybullet_simulates(robot, trajectories, tmp_path):
    """The run directory's URDF loads in PyBullet alone; its inverse dynamics plus the rotor
    inertia and friction noted in it give the plant's torques (payload and link errors included)."""
    traj = trajectories["cosine"]
    with PybulletPlant(robot, mismatch="default", tracking="ideal") as plant:
        (urdf,) = plant.save_model(str(tmp_path))
        expected = plant._inverse(traj.sample(1e-3))
        p = plant.perturbation
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(urdf, useFixedBase=True, flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
                                 physicsClientId=client)
        pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
        ref = traj.sample(1e-3)
        k = ref.t.size // 2
        tau = pybullet.calculateInverseDynamics(body, ref.q[k].tolist(), ref.qd[k].tolist(),
                                                ref.qdd[k].tolist(), physicsClientId=client)
    finally:
        pybullet.disconnect(client)
    total = np.asarray(tau) + p.armature * ref.qdd[k] + p.friction(ref.qd[k])
    assert np.allclose(total, expected[k], atol=1e-9)
    total_mass = sum(float(x) for x in __import__("re").findall(r'<mass value="([^"]+)"', open(urdf).read()))
    moving_mass = sum(robot.model.inertias[k].mass * p.mass_scale[k - 1] for k in range(1, robot.model.njoints))
    assert total_mass == pytest.approx(moving_mass + p.payload, rel=1e-12)      # link errors + the payload


def test_pybullet_reads_the_original_urdfs_like_pinocchio():
    """topto gives PyBullet a URDF with Pinocchio's merged inertias; check that this rewrite hides
    nothing: PyBullet's own parse of the unmodified URDF gives the same rigid-body torques."""
    from topto.robots.robot import load_robot

    rng = np.random.default_rng(0)
    for name in ("topto6", "iiwa"):
        arm = load_robot(name)
        client = pybullet.connect(pybullet.DIRECT)
        try:
            body = pybullet.loadURDF(arm.urdf_path, useFixedBase=True,
                                     flags=pybullet.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
            pybullet.setGravity(0, 0, -9.81, physicsClientId=client)
            for _ in range(5):
                q, qd, qdd = (rng.uniform(-1, 1, arm.dof) for _ in range(3))
                tau = pybullet.calculateInverseDynamics(body, q.tolist(), qd.tolist(), qdd.tolist(),
                                                        physicsClientId=client)
                rigid = arm.inverse_dynamics(q, qd, qdd)[0] - arm.armature * qdd
                assert np.max(np.abs(np.asarray(tau) - rigid) / arm.effort) < 1e-6, name
        finally:
            pybullet.disconnect(client)


@pytest.mark.parametrize("sim", SIMULATORS)
@pytest.mark.parametrize("kwargs, message", [
    ({"tracking": "perfect"}, "tracking must be one of closed-loop, ideal"),
    ({"substeps": 0}, "substeps must be an integer in [1, 1000]"),
    ({"bandwidth_hz": -1.0}, "bandwidth_hz must be a number in (0, 10000]"),
    ({"bandwidth_hz": 250.0}, "a control period of 0.001 s is too long for a 250 Hz servo (bandwidth_hz): "
                              "at most 0.0008 s, or lower bandwidth_hz to at most 200"),
    ({"control_period": 0.1}, "a control period of 0.1 s is too long for a 25 Hz servo"),
    ({"mismatch": "nope"}, "unknown mismatch profile 'nope'"),
])
def test_bad_simulator_options_are_one_line_errors(robot, sim, kwargs, message):
    from topto.core.errors import ToptoError

    with pytest.raises(ToptoError) as info:
        SIMULATORS[sim](robot, **kwargs)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_iiwa_and_panda_agree_across_backends():
    """Other URDFs: meshes, URDF damping (zeroed), locked fingers and mimic joints.

    The three backends, ideal tracking, under ``none`` and ``default``: within 1e-6 of each limit."""
    from topto.core.trajectory import Trajectory
    from topto.paths.spline import SplinePath
    from topto.robots.robot import load_robot

    for name in ("iiwa", "panda"):
        arm = load_robot(name)
        lo = np.where(np.isfinite(arm.position_lower), arm.position_lower, -1.0)
        hi = np.where(np.isfinite(arm.position_upper), arm.position_upper, 1.0)
        mid = 0.5 * (lo + hi)
        path = SplinePath([0.0, 0.5, 1.0], np.array([mid - 0.1 * (hi - lo), mid, mid + 0.1 * (hi - lo)]),
                          arm.joint_names)
        s = np.linspace(0, 1, 60)
        traj = Trajectory(path, s, np.r_[0.0, np.full(58, 1.5), 0.0])
        for profile in ("none", "default"):
            with PinocchioPlant(arm, mismatch=profile) as pin:
                b = pin.execute(traj)
            for sim, plant_class in SIMULATORS.items():
                # The test move is violent (ṡ jumps at both ends): no torque ceiling here.
                with plant_class(arm, mismatch=profile, tracking="ideal", torque_ceiling=None) as plant:
                    a = plant.execute(traj)
                assert np.max(np.abs(a.tau - b.tau) / arm.effort) < 1e-6, (name, profile, sim)


#: A branched arm whose URDF lists joints out of tree order, with a prismatic joint and a
#: ROS <transmission>: PyBullet's joint order then differs from Pinocchio's.
BRANCHED_URDF = """<?xml version="1.0"?>
<robot name="branched">
  <link name="base"/>
  <link name="b1"><inertial><origin xyz="0 0 0.1"/><mass value="1.5"/>
    <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0.002" izz="0.015"/></inertial></link>
  <link name="a1"><inertial><origin xyz="0.1 0 0"/><mass value="2"/>
    <inertia ixx="0.015" ixy="0" ixz="0.001" iyy="0.02" iyz="0" izz="0.02"/></inertial></link>
  <link name="a2"><inertial><origin xyz="0 0 0.05"/><mass value="1"/>
    <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.002"/></inertial></link>
  <link name="a3"><inertial><origin xyz="0.02 0 0"/><mass value="0.5"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial></link>
  <joint name="jb1" type="revolute"><parent link="base"/><child link="b1"/>
    <origin xyz="0 0.3 0.2" rpy="0.3 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" effort="40" velocity="3"/></joint>
  <joint name="ja3" type="revolute"><parent link="a2"/><child link="a3"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="10" velocity="3"/></joint>
  <joint name="ja1" type="revolute"><parent link="base"/><child link="a1"/>
    <origin xyz="0 -0.3 0.2"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="60" velocity="3"/></joint>
  <joint name="ja2" type="prismatic"><parent link="a1"/><child link="a2"/>
    <origin xyz="0.2 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.05" upper="0.1" effort="80" velocity="0.5"/></joint>
  <transmission name="t_ja1"><type>transmission_interface/SimpleTransmission</type>
    <joint name="ja1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="m_ja1"><mechanicalReduction>100</mechanicalReduction></actuator></transmission>
</robot>
"""


def test_branched_prismatic_arm_agrees_across_backends(tmp_path):
    """Joint permutation, a prismatic joint starting at its lower limit (no limit constraint
    may act in either simulator), and a URDF with a <transmission>."""
    from topto.core.trajectory import Trajectory
    from topto.paths.spline import SplinePath
    from topto.robots.robot import load_robot

    urdf = tmp_path / "branched.urdf"
    urdf.write_text(BRANCHED_URDF)
    arm = load_robot(str(urdf))
    with PybulletPlant(arm) as plant:
        assert [plant._joints.index(j) for j in sorted(plant._joints)] != list(range(arm.dof))
    start = np.zeros(arm.dof)
    start[list(arm.joint_names).index("ja2")] = -0.05            # at the prismatic lower limit
    path = SplinePath([0.0, 0.5, 1.0], np.array([start, start + 0.05, start + 0.1]), arm.joint_names)
    traj = Trajectory(path, np.linspace(0, 1, 40), np.r_[0.0, np.full(38, 2.0), 0.0])
    # Link masses off by up to 30% (seed 2: joint ja2's links 21% heavier), no friction.
    heavier = MismatchProfile(name="heavier", mass_error=0.3, seed=2)
    with PinocchioPlant(arm, mismatch="default") as pin:
        exact = pin.execute(traj)
    runs = {}
    for sim, plant_class in SIMULATORS.items():
        with plant_class(arm, mismatch="default", tracking="ideal") as plant:
            assert np.max(np.abs(plant.execute(traj).tau - exact.tau) / arm.effort) < 1e-6, sim
        with plant_class(arm, mismatch=heavier, bandwidth_hz=5.0) as plant:   # a soft servo sags
            runs[sim] = plant.execute(traj)
    assert np.max(np.abs(runs["mujoco"].q - runs["pybullet"].q)) < 1e-9
    assert np.max(np.abs(runs["mujoco"].tau - runs["pybullet"].tau) / arm.effort) < 1e-6
    # Links heavier than the model make the servo sag: the prismatic joint goes below its limit.
    assert runs["pybullet"].q[:, list(arm.joint_names).index("ja2")].min() < -0.05 - 1e-3


@pytest.mark.parametrize("sim", SIMULATORS)
def test_the_torque_ceiling_cuts_a_run_off_and_keeps_its_samples(robot, trajectories, sim):
    """A ceiling at the limit itself: the step-1 line (measured peak 1.003–1.01 on joint 2) is
    cut off at its first sample over, which is the last one kept."""
    from topto.core.errors import DriveFault

    traj = trajectories["line"]
    with SIMULATORS[sim](robot, mismatch="default", torque_limit=TORQUE, torque_ceiling=1.0) as plant:
        with pytest.raises(DriveFault, match=r"joint2 torque .* passed the ceiling 103 N·m .* cut off") as info:
            plant.execute(traj)
    m = info.value.measurement
    assert info.value.kind == "over-torque" and m.info["partial"] is True
    assert 0 < m.t.size < traj.sample(1e-3).t.size
    ratio = np.abs(m.tau) / TORQUE
    assert np.all(ratio[:-1].max(axis=1) <= 1.0 + 0.02)        # before: under the ceiling (± the sensor)
    with SIMULATORS[sim](robot, mismatch="default", torque_limit=TORQUE) as plant:     # default: 3×
        assert plant.execute(traj).info["partial"] is False


def test_a_cut_off_run_can_mark_and_go_on(tmp_path):
    from topto.app.plan import PlanConfig, plan

    result = plan(PlanConfig(path="line", plant="mujoco", learner="dp", out=str(tmp_path), max_interactions=30,
                             torque_trip=1.0, on_trip="mark", mismatch="mild", update="transition"))
    runs = result.summary["interactions"]
    assert runs[0]["partial"] is True and result.summary["final"]["status"] == "violation-free"


@pytest.mark.parametrize("value", [0.5, "high", True])
def test_a_bad_torque_ceiling_is_a_one_line_error(robot, value):
    from topto.core.errors import ToptoError

    with pytest.raises(ToptoError, match="torque_ceiling must be a number in"):
        MujocoPlant(robot, torque_ceiling=value)
