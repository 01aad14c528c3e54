"""topto's built-in plugin: loaded through the ``topto`` entry-point group like any other."""

from __future__ import annotations

from topto.plugins.hookspecs import hookimpl


@hookimpl
def register_plants(register):
    register("pinocchio", "topto.plants.pinocchio_plant:PinocchioPlant",
             summary="exact inverse dynamics of the robot model with a mismatch profile")
    register("mujoco", "topto.plants.mujoco_plant:MujocoPlant",
             summary="MuJoCo simulation of the URDF, servo tracking at 1 kHz, mismatch profile")
    register("pybullet", "topto.plants.pybullet_plant:PybulletPlant",
             summary="PyBullet simulation of the URDF, servo tracking at 1 kHz, mismatch profile")
    register("can-servo", "topto.plants.can.plant:CanServoPlant",
             summary="CiA 402 drives over CAN (python-can), CSP mode; simulated drives on the virtual bus")


@hookimpl
def register_paths(register):
    register("line", "topto.paths.cartesian:line", summary="the paper's straight line, tool down (IK)")
    register("cosine", "topto.paths.cartesian:cosine", summary="the paper's cosine curve, tool down (IK)")
    register("joint", "topto.paths.joint_file:joint_path",
             summary="spline through joint waypoints from a CSV or JSON file")
    register("program", "topto.paths.program:program_path",
             summary="moves run as one path without stopping: a folder of waypoint files, or a .toml listing them")


@hookimpl
def register_learners(register):
    register("topto-sarsa", "topto.learners.topto_sarsa:ToptoSarsaLearner",
             summary="TOPTO-SARSA, paper Algorithm 3 (faithful)")
    register("topto-sarsa-plus", "topto.learners.topto_sarsa_plus:ToptoSarsaPlusLearner",
             summary="TOPTO-SARSA with exact dead-end backups: the grid optimum (fine grids) in ~1 ms")
    register("sarsa", "topto.learners.sarsa:SarsaLearner", summary="classical SARSA, paper Algorithm 2")
    register("dp", "topto.learners.dp:DPLearner", summary="exact grid optimum (backward pass)")


@hookimpl
def register_constraints(register):
    register("kinematic", "topto.core.constraints:KinematicConstraints",
             summary="joint velocity and acceleration limits (eqs. 8-13)")


@hookimpl
def register_updates(register):
    register("paper", "topto.updates.marking:PaperMarking",
             summary="mark the state of every grid segment with a sample over a torque limit")
    register("column", "topto.updates.marking:ColumnMarking",
             summary="the paper's state and every faster state of its column")
    register("transition", "topto.updates.marking:TransitionMarking",
             summary="an accelerating segment's end state, else its start: the transition gets gentler")
    register("torque-map", "topto.updates.torque_map:TorqueMapUpdate",
             summary="fit the path's torque map to every measured sample; plan on its rows, continuous in ṡ")
    register("scaled", "topto.updates.marking:ScaledMarking",
             summary="cap each violating column at ṡ/√(|τ|/τmax): velocity torques scale with ṡ²")


@hookimpl
def register_robots(register):
    from topto.robots import BUILTIN_ROBOTS

    for spec in BUILTIN_ROBOTS:
        register(spec)


@hookimpl
def register_commands(cli):
    from topto.app.servo_sim import register

    register(cli)
