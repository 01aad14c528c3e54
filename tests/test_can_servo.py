"""The can-servo plant on real python-can buses against the simulated CiA 402 drives.

In-process on the ``virtual`` interface, and once across processes through
``topto servo-sim`` and python-can's ``socketcand`` interface on 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import re
import struct
import subprocess
import sys

import numpy as np
import pytest

can = pytest.importorskip("can", reason="python-can is not installed")

from topto.app.plan import PlanConfig, plan  # noqa: E402
from topto.core.errors import ConfigError, PlantError  # noqa: E402
from topto.plants.can import cia402 as C  # noqa: E402
from topto.plants.can.plant import CanServoPlant  # noqa: E402
from topto.testing import demo_trajectory  # noqa: E402

TORQUE = np.array([104, 103, 35, 8, 6.5, 6.5])


def test_bus_load_six_axes_do_not_fit_a_1_ms_cycle_at_1_mbit():
    assert C.frame_bits(0) == 55 and C.frame_bits(6) == 115 and C.frame_bits(8) == 135
    load = C.bus_load(6, 1_000_000, 1e-3)
    assert load.bits == 55 + 6 * (115 + 135) and load.load > 1.5
    assert C.fitting_cycle(6, 1_000_000, 1e-3, 0.8) == pytest.approx(2e-3)
    assert C.fitting_cycle(6, 500_000, 1e-3, 0.8) == pytest.approx(4e-3)
    assert C.fitting_cycle(2, 1_000_000, 1e-3, 0.8) == pytest.approx(1e-3)


def test_a_cycle_the_bus_cannot_carry_is_refused_saying_what_fits(robot):
    with pytest.raises(ConfigError) as info:
        CanServoPlant(robot, cycle_s=1e-3)
    text = str(info.value)
    assert "1555 bits per cycle" in text and "156%" in text and "a 2 ms cycle fits (78%)" in text
    with CanServoPlant(robot) as plant:              # the default fits
        assert plant.control_period == pytest.approx(2e-3) and plant.load.load <= 0.8


def test_statusword_decoding_and_the_way_to_operation_enabled():
    assert C.statusword_state(0x0250) == "switch on disabled"
    assert C.statusword_state(0x0231) == "ready to switch on"
    assert C.statusword_state(0x0233) == "switched on"
    assert C.statusword_state(0x0237) == "operation enabled"
    assert C.statusword_state(0x0218) == "fault"
    assert [C.controlword_for(s) for s in ("switch on disabled", "ready to switch on", "switched on")] == \
        [0x06, 0x07, 0x0F]


def test_scaling_round_trips_within_one_count_and_one_permille():
    s = C.DriveScaling(gear_ratio=120.0, counts_per_rev=1 << 17, rated_torque=1.3)
    for q in (-2.5, -0.1, 0.0, 1e-4, 3.0):
        assert abs(s.radians(s.counts(q)) - q) <= 0.5 * 2 * np.pi / (120 * (1 << 17)) + 1e-15
    for tau in (-150.0, -3.2, 0.0, 47.9):
        assert abs(s.newton_metres(s.permille(tau)) - tau) <= 0.5 * s.torque_step + 1e-12
    assert s.permille(1e9) == 32767                       # int16 saturates


@pytest.fixture(scope="module")
def recorded_run(robot):
    """One run with a bus monitor on the same virtual channel; mismatch none: no sensor noise."""
    trajectory = demo_trajectory(robot)
    channel = "topto-test-monitor"
    monitor = can.Bus(interface="virtual", channel=channel)
    plant = CanServoPlant(robot, channel=channel, mismatch="none", torque_limit=TORQUE)
    try:
        m = plant.execute(trajectory)
        frames = []
        while (msg := monitor.recv(timeout=0.0)) is not None:
            frames.append(msg)
        true_tau = np.array([tau for _, tau in plant._sim.true_torque])
        scalings = plant.scalings
    finally:
        plant.close()
        monitor.shutdown()
    return trajectory, m, frames, true_tau, scalings


def test_each_drive_is_configured_then_walked_to_operation_enabled(recorded_run):
    _, _, frames, _, _ = recorded_run
    for node in range(1, 7):
        writes = [struct.unpack_from("<BHBi", bytes(f.data)) for f in frames
                  if f.arbitration_id == 0x600 + node and f.data[0] & 0xE0 == 0x20]
        objects = [(index, sub) for _, index, sub, _ in writes]
        assert (C.OD.MODES_OF_OPERATION, 0) in objects and (C.OD.INTERPOLATION_PERIOD, 1) in objects
        assert (C.OD.TPDO1_MAPPING, 3) in objects
        assert objects.index((C.OD.TPDO1_COMM, 1)) < objects.index((C.OD.TPDO1_MAPPING, 0))   # invalidated first
        invalid = [v for _, i, sub, v in writes if (i, sub) == (C.OD.TPDO1_COMM, 1)]
        assert invalid[0] & C.PDO_INVALID and invalid[-1] == 0x180 + node                   # valid again
        reads = [struct.unpack_from("<BHB", bytes(f.data))[1:] for f in frames
                 if f.arbitration_id == 0x600 + node and f.data[0] == 0x40]
        assert (C.OD.MAX_TORQUE, 0) in reads and (C.OD.RATED_TORQUE, 0) in reads
        words = [value & 0xFFFF for _, index, _, value in writes if index == C.OD.CONTROLWORD]
        assert words[:3] == [0x06, 0x07, 0x0F] and words[-1] == 0x07      # enable … then switch on (hold)
        mode = next(v for _, i, _, v in writes if i == C.OD.MODES_OF_OPERATION) & 0xFF
        assert mode == C.CSP
    nmt = [bytes(f.data) for f in frames if f.arbitration_id == 0x000]
    assert all(bytes([C.NMT.START, node]) in nmt for node in range(1, 7))
    assert not any(frame[1] == 0 for frame in nmt)          # addressed to our nodes, never to all


def test_pdo_content_and_scaling(recorded_run):
    trajectory, m, frames, _, scalings = recorded_run
    period = 2e-3
    syncs = [k for k, f in enumerate(frames) if f.arbitration_id == 0x080]
    assert len(syncs) >= m.t.size
    # The last SYNC of the run: node 2's TPDO after it is the measurement's last sample.
    last = syncs[-1]
    tpdo = next(f for f in frames[last:] if f.arbitration_id == 0x182)
    status, counts, permille = C.TPDO.unpack(tpdo.data)
    assert C.statusword_state(status) == "operation enabled"
    assert m.q[-1, 1] == pytest.approx(scalings[1].radians(counts), abs=1e-15)
    assert m.tau[-1, 1] == pytest.approx(scalings[1].newton_metres(permille), abs=1e-12)
    # The RPDO before the first run SYNC carries the setpoint two cycles ahead.
    first = syncs[len(syncs) - m.t.size]
    rpdo = [f for f in frames[:first] if f.arbitration_id == 0x201][-1]
    word, target = C.RPDO.unpack(rpdo.data)
    assert word == C.ENABLE_OPERATION and len(rpdo.data) == C.RPDO.size
    assert target == scalings[0].counts(float(trajectory.at(np.array([2 * period])).q[0, 0]))
    assert np.allclose(np.diff(m.t), period) and m.t[-1] >= trajectory.duration


def test_measured_torques_are_the_backing_plants_within_the_quantisation(recorded_run):
    trajectory, m, _, true_tau, scalings = recorded_run
    run = true_tau[-m.t.size:]
    step = np.array([s.torque_step for s in scalings])
    assert np.all(np.abs(m.tau - run) <= 0.5 * step + 1e-9)
    assert np.max(np.abs(m.q - trajectory.at(m.t).q)) < 5e-3          # the drives followed the setpoints
    assert m.info["partial"] is False and m.info["cycle_s"] == pytest.approx(2e-3)


def _plan(tmp_path, trip=None, on_trip="stop", **options):
    """A can-servo plan; ``trip`` and ``on_trip`` are the plan's torque trip (every plant's)."""
    return PlanConfig(path="line", plant="can-servo", learner="dp", out=str(tmp_path), max_interactions=20,
                      plant_options=options, on_trip=on_trip, **({} if trip is None else {"torque_trip": trip}))


def test_topto_plan_can_servo_line_ends_violation_free(tmp_path):
    from typer.testing import CliRunner

    from topto.app.cli import app

    result = CliRunner().invoke(app, ["plan", "--plant", "can-servo", "--path", "line", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    summary = json.load(open(tmp_path / "summary.json"))
    final = summary["final"]
    assert final["status"] == "violation-free" and final["violations"] == 0
    assert summary["interactions"][0]["violations"] > 0 and summary["learner"] == "topto-sarsa-plus"
    assert summary["plant_info"]["bus_load"] == pytest.approx(0.7775)
    assert all(r["samples"] >= r["T"] / 2e-3 for r in summary["interactions"])     # every 2 ms cycle


def test_over_torque_trip_stops_the_loop_and_keeps_the_partial_run(tmp_path):
    from typer.testing import CliRunner

    from topto.app.cli import app

    result = CliRunner().invoke(app, ["plan", "--plant", "can-servo", "--path", "line", "--learner", "dp",
                                      "--torque-trip", "1.0", "--out", str(tmp_path)])
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("topto:")]
    assert result.exit_code == 2 and len(lines) == 1
    assert re.search(r"node 2 \(joint2\): EMCY 0x8311 excess torque .*samples before it are kept", lines[0])
    summary = json.load(open(tmp_path / "summary.json"))
    assert summary["final"]["status"] == "plant-failed" and "0x8311" in summary["final"]["error"]
    (record,) = summary["interactions"]
    assert record["partial"] is True and 0 < record["samples"]
    rows = open(tmp_path / "interactions" / "000" / "measurement.csv").read().splitlines()
    assert len(rows) == record["samples"] + 1
    trajectory_rows = open(tmp_path / "interactions" / "000" / "trajectory.csv").read().splitlines()
    assert len(rows) < len(trajectory_rows) // 2             # the run was cut at the trip


def test_over_torque_trip_can_mark_and_go_on(tmp_path):
    # The tripped samples marked (transition marking; on `mild`, where it converges).
    result = plan(PlanConfig(path="line", plant="can-servo", learner="dp", out=str(tmp_path), max_interactions=20,
                             on_trip="mark", torque_trip=1.0, update="transition", mismatch="mild"))
    runs = result.summary["interactions"]
    assert runs[0]["partial"] is True and runs[0]["marked"] > 0
    assert result.summary["final"]["status"] == "violation-free" and runs[-1]["partial"] is False


def _lead_in(robot, start) -> int:
    """Cycles a first run spends before its first measured sample: the move from the
    simulator's home (0) to ``start`` and the hold there (as the plant computes them)."""
    from topto.plants.can.plant import APPROACH_SPEED, LEAD, _approach

    home = np.clip(np.zeros(robot.dof), robot.position_lower, robot.position_upper)
    approach = _approach(home, start, APPROACH_SPEED * robot.velocity, 2e-3)
    return approach.shape[0] + int(round(0.2 / 2e-3)) + LEAD + 1


@pytest.mark.parametrize("fault, message, samples", [
    # No TPDO at t = 0.1 s: the 50 samples before it.
    ("tpdo-stop", r"node 4 \(joint4\): no TPDO within 200 ms of the SYNC at t = 0.1 s", 50),
    # SYNC lost at t = 0.1 s: the drives still answered that SYNC, so its sample is kept too.
    ("sync-loss", r"node 2 \(joint2\): EMCY 0x8700 SYNC lost .* at t = 0.1 s", 51),
])
def test_faults_in_a_run_keep_the_samples_before_them(robot, line_path, tmp_path, fault, message, samples):
    node = 4 if fault == "tpdo-stop" else 2
    after = _lead_in(robot, line_path.q(0.0)[0]) + 50            # 50 cycles (0.1 s) into run 0
    with pytest.raises(PlantError, match=message):
        plan(_plan(tmp_path, sim_faults=[f"{fault}:node={node},after={after}"], tpdo_timeout_s=0.2))
    summary = json.load(open(tmp_path / "summary.json"))
    (record,) = summary["interactions"]
    assert record["partial"] is True and record["samples"] == samples
    assert summary["final"]["status"] == "plant-failed"
    rows = open(tmp_path / "interactions" / "000" / "measurement.csv").read().splitlines()
    assert len(rows) == samples + 1


def test_a_node_that_never_enables_stops_the_loop_and_loses_no_run(tmp_path):
    """Node 3 enables for run 0 and not for run 1: run 0 stays recorded."""
    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", "plan", "--plant", "can-servo", "--path", "line",
                           "--learner", "dp", "--out", str(tmp_path),
                           "--plant-opt", 'sim_faults=["no-enable:node=3,after=1"]'],
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("topto:")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "node 3 (joint3) did not reach Operation Enabled within 1 s (it is in switched on)" in lines[0]
    summary = json.load(open(tmp_path / "summary.json"))
    assert len(summary["interactions"]) == 1 and summary["interactions"][0]["partial"] is False
    assert os.path.isfile(tmp_path / "interactions" / "000" / "measurement.csv")
    assert summary["final"]["status"] == "plant-failed"


@pytest.mark.parametrize("options, message", [
    ({"bitrate": 2_000_000}, "bitrate must be an integer in [10000, 1000000]"),
    ({"node_ids": "1,2,3"}, "node_ids needs 6 distinct integers"),
    ({"on_trip": "ignore"}, "on_trip must be stop or mark"),
    ({"trip": 0.5}, "trip must be a number in [1, 100]"),
    ({"interface": "socketcand", "host": "192.168.1.20"}, "socketcand host must be loopback"),
    ({"interface": "socketcand", "port": "abc"}, "port must be an integer"),
    ({"interface": "socketcan", "simulate": "mujoco"}, "simulate runs drives on the virtual bus only"),
    ({"cycle_s": 0.0025}, "cycle_s must be a multiple of the control period"),
    ({"pace": "fast"}, "pace must be realtime or lockstep"),
    ({"sim_faults": ["no-enable:node=9"]}, "names node 9, not one of"),
    ({"simulate": "replay"}, "needs a simulated plant"),
    ({"sim_faults": ["melt:node=1"]}, "fault kind must be one of"),
])
def test_bad_options_are_one_line_errors(robot, options, message):
    from topto.core.errors import ToptoError

    with pytest.raises(ToptoError) as info:
        CanServoPlant(robot, **options)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_across_processes_through_socketcand_on_loopback(robot):
    """`topto servo-sim` in its own process; the plant reaches it with python-can's socketcand interface."""
    proc = subprocess.Popen([sys.executable, "-m", "topto.app.cli", "servo-sim", "--port", "0", "--duration", "120",
                             "--mismatch", "none"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        port = int(re.search(r"socketcand on 127\.0\.0\.1:(\d+)", line).group(1))
        trajectory = demo_trajectory(robot)
        with CanServoPlant(robot, interface="socketcand", channel="can0", host="127.0.0.1", port=port,
                           torque_limit=TORQUE, pace="lockstep") as plant:   # the simulator's clock is the SYNC
            assert plant.lockstep and plant.simulate is None
            m = plant.execute(trajectory)
        assert m.t[-1] >= trajectory.duration and np.max(np.abs(m.q - trajectory.at(m.t).q)) < 5e-3
        model = robot.inverse_dynamics(*(lambda r: (r.q, r.qd, r.qdd))(trajectory.at(m.t)))
        assert np.linalg.norm(m.tau - model) / np.linalg.norm(model) < 0.2
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_a_stale_sdo_reply_on_the_bus_is_not_taken_for_the_answer(robot):
    """A late reply to an earlier read of 0x6064 (3 rad) must not become the target position."""
    trajectory = demo_trajectory(robot)
    channel = "topto-test-stale"
    with CanServoPlant(robot, channel=channel, torque_limit=TORQUE) as plant:
        injector = can.Bus(interface="virtual", channel=channel)
        try:
            counts = plant.scalings[0].counts(3.0)
            stale = struct.pack("<BHBi", 0x43, C.OD.POSITION_ACTUAL, 0, counts)
            injector.send(can.Message(arbitration_id=0x581, data=stale, is_extended_id=False))
            m = plant.execute(trajectory)            # no jump to 3 rad, no trip
        finally:
            injector.shutdown()
    assert np.max(np.abs(m.q - trajectory.at(m.t).q)) < 5e-3


def _states(plant):
    return [node.state for node in plant._sim.nodes]


def test_no_drive_is_left_enabled_when_one_cannot_be(robot):
    trajectory = demo_trajectory(robot)
    with CanServoPlant(robot, torque_limit=TORQUE, sim_faults=["no-enable:node=3,after=1"]) as plant:
        plant.execute(trajectory)
        with pytest.raises(PlantError, match=r"node 3 \(joint3\) did not reach Operation Enabled"):
            plant.execute(trajectory)
        assert "operation enabled" not in _states(plant)


def test_a_drive_dropping_out_without_emcy_is_seen_in_its_statusword(robot):
    """A safe-torque-off input: the drive leaves Operation Enabled and says nothing else."""
    with CanServoPlant(robot, torque_limit=TORQUE, sim_faults=["disable:node=5,after=300"]) as plant:
        with pytest.raises(PlantError, match=r"node 5 \(joint5\) left Operation Enabled \(switch on disabled\)"):
            plant.execute(demo_trajectory(robot))
        assert "operation enabled" not in _states(plant)


def test_a_tripped_drive_is_not_reset_without_consent(robot, line_path):
    from conftest import paper_constraints

    from topto.core.problem import build_problem
    from topto.learners.dp import DPLearner

    problem = build_problem(paper_constraints(robot, line_path), 350, 500)
    trajectory = DPLearner().learn(problem).trajectory(problem, line_path)
    with CanServoPlant(robot, torque_limit=TORQUE, trip=1.0) as plant:
        with pytest.raises(PlantError, match="0x8311"):
            plant.execute(trajectory)
        with pytest.raises(PlantError, match=r"node 2 \(joint2\) is in fault 0x8311 .*reset_faults=true"):
            plant.execute(trajectory)
        plant.reset_faults = True                    # what --plant-opt reset_faults=true sets
        with pytest.raises(PlantError, match="0x8311"):   # reset, enabled, moved — and tripped again
            plant.execute(trajectory)


def test_setpoints_beyond_int32_counts_are_refused_before_anything_moves(robot):
    with CanServoPlant(robot, torque_limit=TORQUE, gear_ratio=25000.0) as plant:
        with pytest.raises(ConfigError, match=r"beyond 0x607A's int32: lower gear_ratio"):
            plant.execute(demo_trajectory(robot))
        assert "operation enabled" not in _states(plant) and plant._sim.enables == 0


def test_real_time_pacing_runs_one_sync_per_cycle(robot):
    """The path a real bus takes (here against the in-process drives): SYNCs on a clock."""
    trajectory = demo_trajectory(robot)
    with CanServoPlant(robot, torque_limit=TORQUE, pace="realtime", tpdo_timeout_s=0.5) as plant:
        assert not plant.lockstep
        m = plant.execute(trajectory)
    assert m.t[-1] >= trajectory.duration and m.info["late_syncs"] >= 0
    assert np.max(np.abs(m.q - trajectory.at(m.t).q)) < 5e-3


def test_a_malformed_sdo_frame_is_answered_with_an_abort_and_faults_no_drive(robot):
    """A 1-byte SDO request (``< send 601 1 40 >`` through socketcand) once faulted all six drives."""
    channel = "topto-test-short-sdo"
    with CanServoPlant(robot, channel=channel, torque_limit=TORQUE) as plant:
        injector = can.Bus(interface="virtual", channel=channel)
        try:
            injector.send(can.Message(arbitration_id=0x601, data=b"\x40", is_extended_id=False))
            reply = injector.recv(timeout=2.0)
            while reply is not None and reply.arbitration_id != 0x581:
                reply = injector.recv(timeout=2.0)
        finally:
            injector.shutdown()
        assert reply is not None and C.parse_sdo_response(reply.data)[::3] == ("abort", C.ABORT_COMMAND)
        assert "fault" not in _states(plant)
        m = plant.execute(demo_trajectory(robot))       # and the next run goes through
    assert m.t.size > 100


def _socketcand_client(port):
    import socket

    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    assert sock.recv(64) == b"< hi >"
    sock.sendall(b"< open can0 >")
    assert sock.recv(64) == b"< ok >"
    sock.sendall(b"< rawmode >")
    assert sock.recv(64) == b"< ok >"
    return sock


def test_socketcand_drops_malformed_sends_and_cuts_off_endless_lines(robot):
    """Garbage in a send is dropped (no thread traceback); a line with no ``>`` past MAX_MESSAGE
    closes that client at once (it once cost a minute of CPU); other clients are served."""
    import threading

    from topto.plants.can.socketcand import MAX_CLIENTS, MAX_MESSAGE, SocketcandServer

    channel = "topto-test-socketcand-abuse"
    errors = []
    hook, threading.excepthook = threading.excepthook, errors.append
    server = SocketcandServer(channel, "127.0.0.1", 0).start()
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        sock = _socketcand_client(server.port)
        for bad in (b"< send ZZZ 1 00 >", b"< send 601 9 00 00 00 00 00 00 00 00 00 >", b"< send 601 2 00 >",
                    b"< send 801 1 00 >", b"< send 601 1 1FF >", b"< send 123 1 42 >"):
            sock.sendall(bad)
        got = listener.recv(timeout=5.0)             # only the last, well-formed frame reaches the bus
        assert got is not None and got.arbitration_id == 0x123 and bytes(got.data) == b"\x42"
        assert listener.recv(timeout=0.2) is None
        sock.sendall(b"<" + b"x" * (4 * MAX_MESSAGE))
        sock.settimeout(5)
        assert sock.recv(64) == b""                  # closed by the server
        sock.close()
        clients = [_socketcand_client(server.port) for _ in range(MAX_CLIENTS)]
        extra = __import__("socket").create_connection(("127.0.0.1", server.port), timeout=5)
        assert extra.recv(64) == b""                 # one more than MAX_CLIENTS: refused
        extra.close()
        clients.pop().close()
        for sock in clients:
            sock.close()
    finally:
        listener.shutdown()
        server.stop()
        threading.excepthook = hook
    assert errors == []


def test_nothing_listening_on_the_socketcand_port_is_one_line_not_a_flood(robot, capfd, caplog):
    """python-can retries the connection for 10 s and logged a warning each time (15.7 MB of stderr)."""
    import socket

    with socket.socket() as sock:           # a port nothing listens on: bound, never listening
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        with pytest.raises(PlantError, match="cannot open the socketcand bus") as info:
            CanServoPlant(robot, interface="socketcand", channel="can0", host="127.0.0.1", port=port,
                          torque_limit=TORQUE)
    assert "\n" not in str(info.value)
    out, err = capfd.readouterr()
    assert len(out) + len(err) < 1000, err[:300]
    assert not [r for r in caplog.records if r.name.startswith("can.")], caplog.records[:3]
