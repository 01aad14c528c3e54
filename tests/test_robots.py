"""Robot descriptions: the bundled arm, pybullet's URDFs, package:// URIs, bad URDFs."""

from __future__ import annotations

import numpy as np
import pytest

from topto.core.errors import RobotError, UnknownNameError
from topto.robots import PAPER_TORQUE, bundled_urdf, resolve_package_uris
from topto.robots.robot import Robot, load_robot


def test_topto6_is_a_six_axis_arm(robot):
    assert robot.dof == 6 and robot.name == "topto6"
    assert np.allclose(robot.effort, PAPER_TORQUE)
    assert np.all(robot.velocity > 0)
    mass = sum(robot.model.inertias[k].mass for k in range(1, robot.model.njoints))
    assert 10 < mass < 35
    text = open(bundled_urdf("topto6.urdf")).read()
    assert "<mesh" not in text


@pytest.mark.parametrize("name, dof", [("iiwa", 7), ("panda", 7)])
def test_pybullet_robots_load(name, dof):
    r = load_robot(name)
    assert r.dof == dof
    if name == "panda":
        assert "panda_finger_joint1" not in r.joint_names
        assert all("/meshes/" in line or "package://" not in line for line in r.urdf_xml.splitlines())
        assert "package://" not in r.urdf_xml


def test_package_uris_resolve_relative_to_the_package(tmp_path):
    pkg = tmp_path / "ws" / "my_arm"
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "meshes").mkdir()
    (pkg / "package.xml").write_text("<package><name>my_arm</name></package>")
    urdf = pkg / "urdf" / "arm.urdf"
    text = '<mesh filename="package://my_arm/meshes/link.stl"/>'
    resolved = resolve_package_uris(text, str(urdf))
    assert resolved == f'<mesh filename="{pkg / "meshes" / "link.stl"}"/>'
    with pytest.raises(RobotError, match="cannot resolve package://nowhere/"):
        resolve_package_uris('<mesh filename="package://nowhere/x.stl"/>', str(urdf))


def test_urdf_file_path_is_accepted():
    r = load_robot(bundled_urdf("topto6.urdf"))
    assert r.dof == 6 and r.tool_frame == "tool0"


def test_bad_urdfs_are_refused(tmp_path):
    with pytest.raises(RobotError, match="not found"):
        load_robot(str(tmp_path / "missing.urdf"))
    fixed = tmp_path / "fixed.urdf"
    fixed.write_text('<robot name="r"><link name="a"/><link name="b"/>'
                     '<joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint></robot>')
    with pytest.raises(RobotError, match="no actuated joints"):
        Robot(str(fixed))
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='r'><link")
    with pytest.raises(RobotError):
        Robot(str(broken))
    with pytest.raises(UnknownNameError, match="did you mean 'topto6'"):
        load_robot("topto7")


@pytest.mark.parametrize("case", ["line", "cosine"])
def test_torque_limits_bind_at_step1_on_the_paper_paths(case, request, robot):
    """The scenario is meaningful: the kinematic optimum reaches a torque limit on the nominal
    model (joint 2, within a few percent) without exceeding it everywhere."""
    from topto.learners.dp import DPLearner
    from topto.plants.pinocchio_plant import PinocchioPlant

    problem = request.getfixturevalue(f"{case}_problem")
    path = request.getfixturevalue(f"{case}_path")
    traj = DPLearner().learn(problem).trajectory(problem, path)
    with PinocchioPlant(robot) as plant:
        meas = plant.execute(traj)
    ratio = meas.peak_ratio(PAPER_TORQUE)
    assert 0.97 < ratio.max() < 1.05 and np.argmax(ratio) == 1
    near = (np.abs(meas.tau) > 0.95 * np.array(PAPER_TORQUE)).any(axis=1).mean()
    assert 0 < near < 0.3


def test_plant_torque_includes_the_drives_armature(robot):
    from topto.core.trajectory import Trajectory
    from topto.paths.spline import SplinePath
    from topto.plants.pinocchio_plant import PinocchioPlant

    s = np.linspace(0, 1, 11)
    q0 = np.array([0.1, 0.3, 0.9, 0.0, 0.37, -0.1])
    path = SplinePath(s, q0 + np.outer(s, [0.2, 0.1, -0.1, 0.0, 0.1, 0.2]), robot.joint_names)
    traj = Trajectory(path, np.linspace(0, 1, 21), np.r_[0, np.full(19, 1.0), 0])
    with PinocchioPlant(robot) as plant:
        meas = plant.execute(traj)
        plant.close()  # idempotent
    ref = traj.sample(1e-3)
    k = 10
    import pinocchio as pin

    rigid = robot.model.copy()
    rigid.armature[:] = 0
    tau_rigid = pin.rnea(rigid, rigid.createData(), ref.q[k], ref.qd[k], ref.qdd[k])
    assert np.allclose(meas.tau[k] - tau_rigid, robot.armature * ref.qdd[k], atol=1e-9)
    assert robot.armature[1] > 0


def test_visual_shapes_sit_where_pinocchio_places_them():
    """Each primitive at ``joint_placements(q)[joint] @ placement`` is Pinocchio's own pose of it;
    a robot of meshes (relative paths that cannot load from here) gives none, and no error."""
    import pinocchio as pin

    from topto.robots.robot import _without_meshes, load_robot

    robot = load_robot("topto6")
    shapes = robot.visual_shapes()
    assert {s.kind for s in shapes} == {"box", "cylinder"} and len(shapes) == 12
    geom = pin.buildGeomFromUrdfString(robot.model, _without_meshes(robot.urdf_xml), pin.GeometryType.VISUAL)
    data = pin.GeometryData(geom)
    q = np.array([0.3, -0.7, 1.1, 0.4, -0.9, 2.0])
    poses = robot.joint_placements(q)
    pin.forwardKinematics(robot.model, robot.data, q)
    pin.updateGeometryPlacements(robot.model, robot.data, geom, data)
    for shape, placed in zip(shapes, data.oMg, strict=True):
        frame = np.eye(4) if shape.joint < 0 else poses[shape.joint]
        assert np.allclose(frame @ shape.placement, placed.homogeneous, atol=1e-12)
    assert np.allclose(poses[-1][:3, 3], robot.fk(q)[0])
    assert load_robot("iiwa").visual_shapes() == [] and load_robot("panda").visual_shapes() == []
