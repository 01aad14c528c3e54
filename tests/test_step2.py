"""Step 2, the interaction loop: marking, relearning from the saved state, what is recorded."""

from __future__ import annotations

import json
import os
import types

import numpy as np
import pytest

from topto import hookimpl
from topto.app.plan import PlanConfig, plan
from topto.core.errors import ConfigError, PlantError
from topto.core.measurement import Measurement
from topto.learners.dp import DPLearner
from topto.plants.base import Plant
from topto.plugins import Registry
from topto.updates.marking import PaperMarking
from topto.updates.violations import find_violations


# Marking ------------------------------------------------------------------------------
def test_marking_maps_samples_to_the_states_of_their_segments(line_problem, line_path):
    """A violation at time t marks (i, path[i]) of the segment t lies in — at any sample rate."""
    result = DPLearner().learn(line_problem)
    traj = result.trajectory(line_problem, line_path)
    knots = traj.knot_times
    limit = np.full(6, 10.0)
    for period in (1e-3, 4e-3, 0.37e-3):          # 1 ms, a 4 ms bus cycle, off-grid
        t = np.arange(0.0, traj.duration, period)
        tau = np.zeros((t.size, 6))
        chosen = [40, 41, 200]
        for i in chosen:                               # one violating sample inside segment i
            k = np.flatnonzero((t >= knots[i]) & (t < knots[i + 1]))
            if k.size:
                tau[k[0], 2] = 10.5                    # over on joint 3 only
        m = Measurement(t=t, q=np.zeros((t.size, 6)), tau=tau)
        v = find_violations(traj, m, limit)
        hit = [i for i in chosen if np.any((t >= knots[i]) & (t < knots[i + 1]))]
        assert v.count == len(hit) and list(v.segments) == hit
        marks = PaperMarking().mark(line_problem, result.path, v)
        assert sorted(zip(*np.nonzero(marks), strict=False)) == [(i, result.path[i]) for i in hit]


def test_a_violation_in_the_first_segment_marks_its_end_state(line_problem, line_path):
    result = DPLearner().learn(line_problem)
    traj = result.trajectory(line_problem, line_path)
    t = np.array([0.0, traj.duration])
    m = Measurement(t=t, q=np.zeros((2, 6)), tau=np.array([[0, 0, 11.0, 0, 0, 0], [0] * 6]))
    marks = PaperMarking().mark(line_problem, result.path, find_violations(traj, m, np.full(6, 10.0)))
    assert list(zip(*np.nonzero(marks), strict=False)) == [(1, result.path[1])]      # (0, 0) cannot be excluded


# The loop on the real plants ---------------------------------------------------------------
#: Per-joint torque limits for the Pinocchio plant's loop: its ideal tracking has no servo
#: ripple, so with the paper's limits the default mismatch leaves no violation; joint 2 at
#: 101 N·m gives it work (5 runs on the line, 11 on the cosine).
#: PyBullet's drive friction (solved per joint) differs from MuJoCo's friction-loss constraint:
#: at the paper's limits the cosine's step-1 run peaks at 0.998 there; 102 N·m on joint 2 gives
#: both paths work.
LOOP_TORQUE = {"pinocchio": [104, 101, 35, 8, 6.5, 6.5], "mujoco": None,
               "pybullet": [104, 102, 35, 8, 6.5, 6.5]}
PLANTS = tuple(LOOP_TORQUE)


@pytest.fixture(scope="module")
def loops(tmp_path_factory):
    """Both paper paths on every plant with the default mismatch (dp relearns: fast)."""
    runs = {}
    for plant in PLANTS:
        for path in ("line", "cosine"):
            out = tmp_path_factory.mktemp("loop") / f"{plant}-{path}"
            torque = LOOP_TORQUE[plant]
            # The marking loop (its T only grows, its marks are avoided): transition on `mild`.
            runs[plant, path] = plan(PlanConfig(path=path, plant=plant, learner="dp", out=str(out), mismatch="mild",
                                                update="transition", torque=torque, max_interactions=400))
    return runs


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("path", ["line", "cosine"])
def test_loop_ends_with_no_violation(loops, plant, path):
    result = loops[plant, path]
    summary = result.summary
    first, last = summary["interactions"][0], summary["interactions"][-1]
    assert first["violations"] > 0 and max(first["max_torque_ratio"]) > 1.0     # step 2 had work
    assert summary["final"]["status"] == "violation-free"
    assert last["violations"] == 0 and max(last["max_torque_ratio"]) <= 1.0
    # Limits at every measured sample of the final run, from the file on disk.
    rows = np.loadtxt(os.path.join(result.run_dir, "interactions", f"{last['k']:03d}", "measurement.csv"),
                      delimiter=",", skiprows=1)
    tau = rows[:, 2 + 6: 2 + 12]
    assert np.all(np.abs(tau) <= np.array(summary["limits"]["torque"]))
    # Each relearn avoided every state marked before it, and T never got shorter.
    times = [r["T"] for r in summary["interactions"]]
    assert all(b >= a - 1e-12 for a, b in zip(times, times[1:], strict=False))
    assert not np.any(result.problem.marked & result.problem.feasible)
    assert summary["final"]["T"] >= summary["step1"]["T"]


def test_run_directory_records_every_interaction(loops):
    result = loops["mujoco", "cosine"]
    out, summary = result.run_dir, result.summary
    on_disk = json.load(open(os.path.join(out, "summary.json")))
    assert on_disk["final"] == json.loads(json.dumps(summary["final"]))
    assert on_disk["mismatch"]["name"] == "mild"
    assert {"plant_model.xml", "robot.urdf", "summary.json", "path.csv"} <= set(os.listdir(out))
    for record in summary["interactions"]:
        folder = os.path.join(out, "interactions", f"{record['k']:03d}")
        header = open(os.path.join(folder, "measurement.csv")).readline().strip().split(",")
        assert header[:2] == ["t", "segment"] and "tau_joint3" in header and "error_joint6" in header
        with open(os.path.join(folder, "marked.csv")) as fh:
            assert fh.readline().strip() == "i,j,s,sd"
            assert len(fh.readlines()) == record["marked"]
        for key in ("k", "T", "violations", "max_torque_ratio", "marked", "learn_s", "plant_s"):
            assert key in record
    assert summary["final"]["interactions"] == len(summary["interactions"])


def test_the_relearn_starts_from_the_saved_state(tmp_path):
    """TOPTO-SARSA relearns from its specialised Q: far fewer episodes than step 1."""
    result = plan(PlanConfig(path="cosine", plant="mujoco", out=str(tmp_path), max_interactions=4, mismatch="mild",
                             update="transition"))
    records = result.summary["interactions"]
    assert len(records) >= 2
    step1 = result.summary["step1"]["episodes"]
    assert all(r["episodes"] * 5 < step1 for r in records[1:]), (step1, [r["episodes"] for r in records])


@pytest.mark.slow
def test_seeded_loops_repeat(tmp_path):
    a = plan(PlanConfig(path="line", plant="mujoco", learner="dp", out=str(tmp_path / "a"), max_interactions=5))
    b = plan(PlanConfig(path="line", plant="mujoco", learner="dp", out=str(tmp_path / "b"), max_interactions=5))
    def strip(s):
        return [{k: v for k, v in r.items() if not k.endswith("_s")} for r in s["interactions"]]
    assert strip(a.summary) == strip(b.summary)


# A plant that fails mid-run ------------------------------------------------------------
class _FlakyPlant(Plant):
    """Test fake: the Pinocchio plant's physics that fails on its third run (as a diverging simulation would)."""

    name = "flaky"

    def __init__(self, robot, *, control_period=1e-3, seed=0, mismatch="default", torque_limit=None,
                 velocity_limit=None, fail="raise"):
        from topto.plants.pinocchio_plant import PinocchioPlant

        self.inner = PinocchioPlant(robot, control_period=control_period, seed=seed, mismatch=mismatch,
                                    torque_limit=torque_limit, velocity_limit=velocity_limit)
        self.control_period, self.fail, self.runs = control_period, fail, 0

    def execute(self, trajectory):
        self.runs += 1
        m = self.inner.execute(trajectory)
        if self.runs == 3:
            if self.fail == "raise":
                raise FloatingPointError("simulation diverged")
            tau = m.tau.copy()
            tau[10, 1] = np.nan
            return Measurement(t=m.t, q=m.q, tau=tau)
        return m


def _registry_with(hook: str, name: str, target) -> Registry:
    """The built-ins plus a test plugin whose ``hook`` registers ``name`` → ``target``."""
    plugin = types.ModuleType(f"{name}_plugin")

    def register_one(register):
        register(name, target, summary="test fake")

    setattr(plugin, hook, hookimpl(register_one, specname=hook))
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, f"{name}-plugin", "0")
    return reg


@pytest.mark.parametrize("fail, message", [("raise", "simulation diverged"),
                                           ("nan", "tau contains NaN")])
def test_a_plant_failing_mid_run_stops_the_loop_and_keeps_the_runs(tmp_path, fail, message):
    with pytest.raises(PlantError) as info:
        plan(PlanConfig(path="cosine", plant="flaky", learner="dp", out=str(tmp_path), torque=LOOP_TORQUE["pinocchio"],
                        plant_options={"fail": fail}), registry=_registry_with("register_plants", "flaky", _FlakyPlant))
    assert "run 2" in str(info.value) and message in str(info.value) and str(tmp_path) in str(info.value)
    summary = json.load(open(tmp_path / "summary.json"))
    assert len(summary["interactions"]) == 2 and summary["final"]["status"] == "plant-failed"
    for k in (0, 1):
        assert (tmp_path / "interactions" / f"{k:03d}" / "measurement.csv").exists()


class _BadMarking(PaperMarking):
    """Test fake: a plugin strategy returning a mask of the wrong shape."""

    name = "bad"

    def mark(self, problem, path, violations):
        return np.ones((3, 3), bool)


def test_a_bad_marking_plugin_is_answered_and_the_run_kept(tmp_path):
    reg = _registry_with("register_markings", "bad", _BadMarking)
    from topto.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"update 'bad' returned a bool array of shape \(3, 3\)"):
        plan(PlanConfig(path="cosine", learner="dp", marking="bad", torque=LOOP_TORQUE["pinocchio"], out=str(tmp_path)),
             registry=reg)
    summary = json.load(open(tmp_path / "summary.json"))
    assert summary["final"]["status"] == "marking-failed" and len(summary["interactions"]) == 1
    assert (tmp_path / "interactions" / "000" / "measurement.csv").exists()



def test_verify_repeats_the_clean_trajectory_and_ends_only_when_all_are_clean(tmp_path):
    """--verify 3: the clean final trajectory is run 3 more times, each recorded as a
    verification; the loop ends violation-free only then."""
    # The mild profile: two runs to violation-free, the verifications are what is under test.
    plain = plan(PlanConfig(path="line", plant="mujoco", learner="dp", out=str(tmp_path / "a"), max_interactions=40,
                            mismatch="mild"))
    verified = plan(PlanConfig(path="line", plant="mujoco", learner="dp", out=str(tmp_path / "b"),
                               max_interactions=40, verify=3, mismatch="mild"))
    runs = verified.summary["interactions"]
    assert verified.summary["final"]["status"] == "violation-free"
    assert [r["verification"] for r in runs[-3:]] == [True, True, True] and runs[-4]["verification"] is False
    assert all(r["violations"] == 0 for r in runs[-4:])
    assert len({r["T"] for r in runs[-4:]}) == 1                     # the same trajectory, run again
    assert len(runs) >= len(plain.summary["interactions"]) + 3
    with pytest.raises(ConfigError, match="verify must be an integer in"):
        plan(PlanConfig(path="line", verify=-1, out=str(tmp_path / "c")))


def test_a_verification_run_over_a_limit_sends_the_loop_back_to_marking(tmp_path):
    """The Pinocchio plant's sensor noise (0.5%) makes runs at the joint-2 limit clean or not by
    chance: with --verify 5 a dirty verification marks and relearns, and the end is 6 clean in a row."""
    result = plan(PlanConfig(path="line", plant="pinocchio", learner="dp", marking="paper", out=str(tmp_path),
                             torque=LOOP_TORQUE["pinocchio"], max_interactions=200, verify=5, mismatch="mild"))
    runs = result.summary["interactions"]
    assert result.summary["final"]["status"] == "violation-free"
    assert all(r["violations"] == 0 for r in runs[-6:]) and all(r["verification"] for r in runs[-5:])
    assert any(r["verification"] and r["violations"] > 0 for r in runs)      # one was caught out


def test_a_median_filter_ignores_a_single_sample_spike_and_keeps_a_real_excursion(line_problem, line_path):
    from topto.core.measurement import Measurement
    from topto.learners.dp import DPLearner
    from topto.updates.violations import find_violations

    trajectory = DPLearner().learn(line_problem).trajectory(line_problem, line_path)
    t = np.arange(0, trajectory.duration, 1e-3)
    limit = np.full(6, 10.0)
    tau = np.full((t.size, 6), 5.0)
    tau[100, 2] = 10.5                                 # one noisy sample
    tau[300:302, 4] = -10.5                            # two samples: an excursion
    m = Measurement(t=t, q=np.zeros((t.size, 6)), tau=tau)
    raw = find_violations(trajectory, m, limit)
    filtered = find_violations(trajectory, m, limit, window=3)
    assert raw.count == 3 and np.flatnonzero(filtered.over).tolist() == [300, 301]
    assert np.array_equal(filtered.ratio, raw.ratio)     # peaks are reported raw
    assert find_violations(trajectory, m, limit, margin=0.6).count == t.size     # 5 > 0.4 × 10


def test_a_torque_margin_keeps_the_final_run_that_far_below_the_limits(tmp_path):
    result = plan(PlanConfig(path="line", plant="pinocchio", learner="dp", out=str(tmp_path),
                             torque=LOOP_TORQUE["pinocchio"], max_interactions=300, torque_margin=0.02))
    final = result.summary["final"]
    assert final["status"] == "violation-free" and max(final["max_torque_ratio"]) <= 0.98
    assert result.summary["marking"]["torque_margin"] == 0.02
    with pytest.raises(ConfigError, match="torque filter must be an odd integer"):
        plan(PlanConfig(path="line", torque_filter=2, out=str(tmp_path / "x")))


def test_ctrl_c_in_the_loop_keeps_the_runs_and_says_how_to_go_on(tmp_path):
    from topto.core.errors import Interrupted

    def stop_after_first(record):
        if record["k"] == 0:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted, match=r"after 1 complete run\(s\) on the plant, kept in .*topto plan --resume"):
        plan(PlanConfig(path="line", plant="mujoco", learner="dp", out=str(tmp_path)), on_interaction=stop_after_first)
    summary = json.load(open(tmp_path / "summary.json"))
    assert summary["final"]["status"] == "interrupted" and len(summary["interactions"]) == 1
    assert os.path.isfile(tmp_path / "interactions" / "000" / "measurement.csv")
    assert os.path.isfile(tmp_path / "plan.json")          # what --resume runs again


def test_a_resume_on_a_profile_that_changed_since_is_refused(tmp_path):
    """`default` changed in 0.2.0: a run directory made on the old one must not go on on the new."""
    from topto.app.plan_record import resume_config

    out = tmp_path / "run"
    plan(PlanConfig(path="line", plant="pinocchio", learner="dp", out=str(out), max_interactions=1))
    summary = json.loads((out / "summary.json").read_text())
    summary["mismatch"]["payload"] = 0.5                          # as the old `default` had it
    (out / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(ConfigError, match=r"made on mismatch profile 'default' as it was then"):
        plan(resume_config(str(out)), resume=True)
