"""The two-step method (topto/method.py): its updates see every run, change the problem in more
than one way, and the module stays readable (short, no file I/O)."""

from __future__ import annotations

import ast
import json
import os
import types

import numpy as np
import pytest

from topto import hookimpl
from topto.app.plan import PlanConfig, plan
from topto.core.constraints import KinematicConstraints
from topto.core.problem import build_problem
from topto.learners.dp import DPLearner
from topto.method import Method, Observer
from topto.paths.cartesian import cosine
from topto.plants.context import PlantContext
from topto.plants.mismatch import load_profile
from topto.plants.pinocchio_plant import PinocchioPlant
from topto.plants.wrappers import wrap
from topto.plugins import Registry
from topto.robots.limits import resolve_limits
from topto.robots.robot import load_robot
from topto.updates.base import Change, Update
from topto.updates.marking import PaperMarking

METHOD = os.path.join(os.path.dirname(__file__), os.pardir, "topto", "method.py")
#: Torque limits low enough that step 1 exceeds them on the nominal-model plant (N·m).
TORQUE = [104, 103, 30, 8, 6.5, 6.5]


class HistoryProbe(PaperMarking):
    """Test fake: the paper's marking, recording how many runs each call was shown."""

    name = "history-probe"
    seen: list = []

    def update(self, problem, history):
        HistoryProbe.seen.append([run.k for run in history])
        return super().update(problem, history)


def _registry(name, target):
    plugin = types.ModuleType("probe_plugin")
    plugin.register_updates = hookimpl(lambda register: register(name, target, summary="test fake"),
                                       specname="register_updates")
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "probe", "0")
    return reg


def test_a_third_party_update_sees_every_run_so_far_and_acts_like_the_marking_it_wraps(tmp_path):
    HistoryProbe.seen = []
    common = dict(path="cosine", learner="dp", torque=TORQUE, max_interactions=20)
    probed = plan(PlanConfig(**common, update="history-probe", out=str(tmp_path / "probe")),
                  registry=_registry("history-probe", HistoryProbe))
    paper = plan(PlanConfig(**common, update="paper", out=str(tmp_path / "paper")))
    runs = len(probed.interactions)
    assert runs >= 3, "the case must need several updates to show the history"
    assert HistoryProbe.seen == [list(range(k + 1)) for k in range(runs - 1)]
    assert [r["T"] for r in probed.summary["interactions"]] == [r["T"] for r in paper.summary["interactions"]]
    assert probed.summary["final"]["status"] == paper.summary["final"]["status"]


class Slower(Update):
    """Test fake: an update that replaces the constraint rows (halved accelerations) and marks nothing."""

    name = "slower"

    def __init__(self, path, limits):
        self.constraints = KinematicConstraints(path, limits["velocity"], limits["acceleration"] * 0.5)

    def update(self, problem, history):
        return Change(constraints=self.constraints)


class CosineCase:
    """The cosine path of topto6 on a 120×120 grid with the torque limits TORQUE, run on the
    Pinocchio plant through the wrappers: what the method tests below share."""

    def __init__(self):
        robot = load_robot("topto6")
        self.limits = resolve_limits(robot, torque=TORQUE)
        self.path = cosine(robot)
        self.problem = build_problem(KinematicConstraints(self.path, self.limits["velocity"],
                                                          self.limits["acceleration"]), 120, 120)
        self.robot = robot

    def method(self, update, max_runs: int, observer, mismatch: str = "default"):
        """A Method on this case and its (wrapped, still open) plant."""
        limits = self.limits
        context = PlantContext(self.robot, 1e-3, 0, limits["torque"], limits["velocity"], limits["acceleration"],
                               load_profile(mismatch))
        plant = wrap(PinocchioPlant.from_context(context), context)
        return Method(self.problem, DPLearner(), self.path, plant, update, limits["torque"], max_runs=max_runs,
                      observer=observer), plant


@pytest.fixture(scope="module")
def case():
    return CosineCase()


class Collect(Observer):
    def __init__(self):
        self.runs = []

    def run_finished(self, run):
        self.runs.append(run)


def test_an_update_can_replace_the_constraint_rows_and_the_method_relearns_on_them(case):
    limits, seen = case.limits, Collect()
    method, plant = case.method(Slower(case.path, limits), 2, seen, mismatch="none")
    with plant:
        outcome = method.run()
    assert [run.k for run in seen.runs] == [0, 1] and outcome.status in ("max-interactions", "violation-free")
    first, second = seen.runs
    assert not first.clean and not first.marked.any()
    assert second.learned.T > first.learned.T * 1.2      # halved accelerations: a slower time law
    assert np.max(np.abs(second.trajectory.sample(1e-3).qdd) / limits["acceleration"]) < 0.8


def test_the_method_module_is_short_and_does_no_file_io():
    source = open(METHOD, encoding="utf-8").read()
    # 250 until the improvement after a clean run (torque-map), its replay on resume, the
    # update's time counted in the relearn and the continuous solve as fallback came in; 290
    # until each run was kept within the jerk limits.
    assert len(source.splitlines()) < 300
    imported = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module.split(".")[0])
    assert not imported & {"os", "json", "pathlib", "shutil", "io"}, imported
    assert "open(" not in source and "print(" not in source


def test_plan_is_wiring_of_under_a_hundred_lines():
    from topto.app import plan as module

    tree = ast.parse(open(module.__file__, encoding="utf-8").read())
    fn = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "plan")
    body_start = fn.body[1].lineno if isinstance(fn.body[0], ast.Expr) else fn.body[0].lineno   # after the docstring
    assert fn.end_lineno - body_start < 100


def test_a_bad_update_option_is_one_line(tmp_path):
    from topto.core.errors import ConfigError

    with pytest.raises(ConfigError, match="update 'paper' has no option power"):
        plan(PlanConfig(path="cosine", learner="dp", out=str(tmp_path), update="paper",
                        update_options={"power": 1}))
    assert not os.path.exists(tmp_path / "summary.json") or json.load(open(tmp_path / "summary.json"))


def test_the_update_in_the_plugin_guide_runs_as_written(tmp_path):
    """docs/plugins.md's example update, executed as printed, ends a plan violation-free."""
    guide = open(os.path.join(os.path.dirname(__file__), os.pardir, "docs", "plugins.md"), encoding="utf-8").read()
    section = guide.split("## Writing a step-2 update", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    namespace: dict = {}
    exec(compile(code, "docs/plugins.md", "exec"), namespace)
    update = namespace["Escalating"]
    result = plan(PlanConfig(path="cosine", learner="dp", torque=TORQUE, max_interactions=12, update=update.name,
                             out=str(tmp_path)), registry=_registry(update.name, update))
    assert result.summary["final"]["status"] in ("violation-free", "max-interactions")
    marked = [r["marked"] for r in result.summary["interactions"][:-1]]
    assert all(m > 0 for m in marked) and max(marked) > 1      # a column that went over twice escalated


class Tighten(Update):
    """Test fake: each run over a limit tightens the acceleration rows by 1 % more (a change of
    rows that depends on the whole history) and marks the paper's states."""

    name = "tighten"

    def __init__(self, limits):
        self.limits = limits

    def update(self, problem, history):
        over = sum(not run.clean for run in history)
        rows = KinematicConstraints(history[-1].trajectory.path, self.limits["velocity"],
                                    self.limits["acceleration"] * 0.99 ** over)
        return Change(marks=PaperMarking().update(problem, history).marks, constraints=rows)


def test_resuming_after_a_change_of_rows_rebuilds_the_problem_the_runs_left(case):
    def method(observer):
        return case.method(Tighten(case.limits), 5, observer)

    whole, plant = method(Collect())
    with plant:
        full = whole.run()
    assert len(full.runs) >= 4 and len({run.learned.T for run in full.runs}) >= 3
    for cut in (1, 2, 3):
        again, plant = method(Collect())
        with plant:
            plant.continue_after(cut)
            resumed = again.run(full.runs[0].learned, full.runs[:cut])
        assert [r.learned.T for r in resumed.runs] == [r.learned.T for r in full.runs]
        assert resumed.status == full.status
        assert np.array_equal(resumed.problem.actions.hi, full.problem.actions.hi)


class Shrink(Update):
    """Test fake: each run over a limit gets acceleration rows 15 % tighter (no marks)."""

    name = "shrink"

    def __init__(self, limits):
        self.limits = limits

    def update(self, problem, history):
        return Change(constraints=KinematicConstraints(history[-1].trajectory.path, self.limits["velocity"],
                                                       self.limits["acceleration"] * 0.85 ** len(history)))


def test_new_rows_are_discretised_on_the_grid_of_step_1_so_what_runs_is_what_was_learnt(case):
    seen = Collect()
    method, plant = case.method(Shrink(case.limits), 3, seen)
    with plant:
        outcome = method.run()
    assert outcome.status in ("violation-free", "max-interactions") and len(seen.runs) >= 2
    assert np.array_equal(outcome.problem.grid.sd, case.problem.grid.sd)
    for run in seen.runs:      # the time law executed is the one learnt (same ṡ axis)
        assert abs(run.trajectory.duration - run.learned.T) < 1e-9


class _StopsThenFails(PinocchioPlant):
    """Test fake: the real Pinocchio plant whose drives stop run 0 half-way, and whose bus is down after."""

    name = "stops-then-fails"
    calls = 0

    def execute(self, trajectory):
        from topto.core.errors import DriveFault, PlantError

        _StopsThenFails.calls += 1
        measurement = super().execute(trajectory)
        if _StopsThenFails.calls == 1:
            half = measurement.t.size // 2
            cut = type(measurement)(measurement.t[:half], measurement.q[:half], measurement.tau[:half])
            raise DriveFault("drive 3 faulted", kind="fault", measurement=cut)
        raise PlantError("bus is down")


def test_a_failure_after_a_resumed_stopped_run_is_not_reported_as_that_run(tmp_path):
    from topto.core.errors import PlantError

    plugin = types.ModuleType("flaky_plugin")
    plugin.register_plants = hookimpl(lambda register: register("stops-then-fails", _StopsThenFails))
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "flaky", "0")
    config = PlanConfig(path="cosine", learner="dp", plant="stops-then-fails", out=str(tmp_path))
    _StopsThenFails.calls = 0
    with pytest.raises(PlantError, match="samples before it are kept"):
        plan(config, registry=reg)
    with pytest.raises(PlantError) as info:
        plan(config, registry=reg, resume=True)
    assert "bus is down" in str(info.value) and "samples before it" not in str(info.value)
    final = json.load(open(tmp_path / "summary.json"))["final"]
    assert final == {"status": "plant-failed", "error": "run 1: bus is down", "interactions": 1}
