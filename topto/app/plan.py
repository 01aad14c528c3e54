"""``topto plan`` as a Python API: the wiring of the two-step method; the CLI only calls it.

:func:`plan` resolves every name of a :class:`PlanConfig` through the plugin
registry, builds the problem, opens the plant (wrapped in the safety gate and the
torque trip), and runs :class:`topto.method.Method` with the run directory's
recorder as its observer. ``--resume`` is the same method given the runs read back.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from topto.app.baseline_runs import oracle_ratio, run_on_plant
from topto.app.options import PlanConfig
from topto.app.plan_record import PLAN_FILE, plan_record, refuse_another_run, resume_config, summary_header
from topto.app.wiring import create, learner_for, plant_context, preflight
from topto.core.errors import ConfigError, Interrupted, MeasurementPending, ToptoError
from topto.core.files import write_json
from topto.core.problem import build_problem
from topto.learners import _kernels
from topto.method import Method, Outcome
from topto.paths.program import ProgramPath, junction_records
from topto.plants.wrappers import wrap
from topto.robots.limits import resolve_limits
from topto.robots.robot import load_robot
from topto.runs.checkpoint import STEP1_FILE, committed_folders, fingerprint
from topto.runs.layout import lock, prepare_out
from topto.runs.recorder import Recorder
from topto.runs.resume import Earlier, read_earlier
from topto.runs.summary import now
from topto.updates.base import Run, UpdateContext

__all__ = ["PlanConfig", "PlanResult", "plan", "preflight", "resume_config", "PLAN_FILE"]


@dataclass
class PlanResult:
    """What :func:`plan` produced: the summary (``summary.json``), the run directory, every run."""

    config: PlanConfig
    summary: dict
    run_dir: str
    robot: object
    path: object
    problem: object
    learn: object
    interactions: list[Run] = field(default_factory=list)

    @property
    def final(self) -> Run | None:
        """The last run (None if nothing was executed)."""
        return self.interactions[-1] if self.interactions else None


def plan(config: PlanConfig, *, registry=None, progress: Callable[[int, int], None] | None = None,
         stage: Callable[[str], None] | None = None,
         on_interaction: Callable[[dict], None] | None = None, resume: bool = False) -> PlanResult:
    """Run both steps and write the run directory.

    Args:
        config: What to run.
        resume: Continue the runs already in ``config.out`` (see :func:`resume_config`).
        registry: Plugin registry (default: the installed plugins).
        progress: ``progress(episodes_done, episode_cap)`` while learning.
        stage: ``stage(message)`` as each stage starts.
        on_interaction: ``on_interaction(record)`` after each run, with its ``summary.json`` entry.

    Raises:
        PlantError, LearningError, SafetyError, MeasurementPending: the method stopped; the runs
            made so far are on disk and ``summary.json`` says why.
    """
    say = stage or (lambda message: None)
    checked = preflight(config, registry)
    made = not resume and (config.out is None or not os.path.exists(config.out))
    # The default folder's parent too, when this plan is the one that makes it.
    made_base = config.out is None and not os.path.exists("runs")
    out = prepare_out(config.out)
    held = lock(out)            # two processes never write one run directory
    try:
        record = plan_record(out, config, takes_mismatch=checked.profile is not None)
        refuse_another_run(out, record)
        complete = committed_folders(out)
        if not resume and complete:
            raise ConfigError(f"{out} holds {len(complete)} complete run(s) of this configuration: "
                              f"continue them with --resume {out}, or choose another --out")
        say(f"loading robot {config.robot}")
        robot = load_robot(config.robot, checked.registry)
        limits = resolve_limits(robot, config.velocity, config.acceleration, config.torque, config.jerk)
        say(f"building path {config.path}")
        path = checked.path(robot)
        constraints = create(checked, "constraints", path, velocity=limits["velocity"],
                             acceleration=limits["acceleration"])
        say("compiling the learning kernels (numba, cached after the first run)")
        t_warm = time.perf_counter()
        _kernels.warm_up()
        warm_s = time.perf_counter() - t_warm
        grid = config.grid or tuple(path.default_grid)
        say(f"discretising the phase plane ({grid[0]}x{grid[1]})")
        problem = build_problem(constraints, *grid, boundary=(config.start_velocity, config.end_velocity))
        learner = learner_for(checked, config)
        # An update plans to the limit a run is judged against: --torque-margin below the torque limit.
        judged = np.asarray(limits["torque"], dtype=float) * (1.0 - config.torque_margin)
        checked.update.prepare(UpdateContext(robot, path, limits["velocity"], limits["acceleration"], judged,
                                             limits.get("jerk"), problem.boundary))
        digest = fingerprint(problem, robot, path.derivatives(problem.grid.s)[0], limits)
        if not resume or not os.path.isfile(os.path.join(out, PLAN_FILE)):
            write_json(os.path.join(out, PLAN_FILE), record)     # what --resume will run again
        earlier = read_earlier(out, digest, learner, problem, path) if resume else Earlier()
        _refuse_another_plant(earlier, checked.profile, out)
        summary = summary_header(config, robot, checked.path_name, checked.path_file, checked.profile, learner,
                                 checked.update, problem, warm_s, limits)
        if earlier.step1 is not None:
            say(f"step 1 read back from {STEP1_FILE}; {len(earlier.runs)} complete run(s) on the plant")
            summary["created"] = earlier.created or summary["created"]
            summary["resumed"] = earlier.resumed + [{"at": now(), "after_runs": len(earlier.runs)}]
        recorder = Recorder(out, summary, robot, problem, path, constraints, learner, digest,
                            config.control_period, limits, on_interaction, say, step1_saved=earlier.step1 is not None)
        say(f"opening plant {config.plant}")
        context = plant_context(config, robot, limits, checked.profile, out)
        with wrap(create(checked, "plant", context, **config.plant_options), context) as plant:
            summary["plant_info"] = plant.describe()
            summary["plant_model_files"] = [os.path.basename(f) for f in plant.save_model(out)]
            if earlier.runs:
                plant.continue_after(len(earlier.runs))     # seeded noise streams go on where they were
                recorder.restore(earlier.runs)
            method = Method(problem, learner, path, plant, checked.update, limits["torque"],
                            config.max_interactions, config.verify, config.torque_margin, config.torque_filter,
                            config.on_trip == "mark", progress, recorder, jerk=limits.get("jerk"))
            try:
                outcome = method.run(earlier.step1, earlier.runs)
            except KeyboardInterrupt:
                if not recorder.step1_saved:      # Ctrl-C while learning step 1: nothing to record yet
                    raise
                recorder.interrupted()
                raise Interrupted(f"interrupted after {len(summary['interactions'])} complete run(s) on the "
                                  f"plant, kept in {out}; run it again with: topto plan --resume {out}") from None
            if isinstance(path, ProgramPath) and outcome.runs:
                # How the last run passes each junction: the boundary velocities that chain the moves.
                summary["program"] = {"parts": list(path.parts),
                                      "junctions": junction_records(path, outcome.runs[-1].trajectory)}
            recorder.finished(outcome)
            _raise_if_stopped(outcome, out)
            _baselines(config, earlier, summary, path, limits, robot, problem, plant, out, say)
        return PlanResult(config, summary, out, robot, path, outcome.problem, outcome.runs[0].learned,
                          outcome.runs)
    except OSError as exc:
        # A full disk or a removed folder: every run committed before is whole on disk.
        raise ConfigError(f"cannot write {exc.filename or out}: {exc.strerror or exc}; the complete runs are "
                          f"kept in {out}: fix it, then continue with: topto plan --resume {out}") from None
    except Interrupted:
        raise
    except KeyboardInterrupt:
        # Ctrl-C anywhere else (learning step 1, opening the plant, a baseline): say where, and how to go on.
        where = ("while learning step 1 (nothing ran on the plant)" if not os.path.exists(
            os.path.join(out, STEP1_FILE)) else
            f"after {len(committed_folders(out))} complete run(s) on the plant, kept in {out}")
        raise Interrupted(f"interrupted {where}; run it again with: topto plan --resume {out}") from None
    finally:
        held.close()
        failed = sys.exc_info()[1]
        if made and isinstance(failed, ToptoError) and not isinstance(failed, (Interrupted, MeasurementPending)):
            _drop_if_empty(out, made_base)


def _drop_if_empty(out: str, base: bool = False) -> None:
    """Remove a run directory this plan made when it failed before recording anything (only its
    lock and configuration in it): a bad input leaves no empty ``runs/plan-<time>/`` behind, nor
    the ``runs/`` it made for it (``base``)."""
    try:
        if set(os.listdir(out)) <= {".topto.lock", PLAN_FILE}:
            shutil.rmtree(out)
            if base:
                os.rmdir(os.path.dirname(out))      # only if empty: another plan may have begun in it
    except OSError:
        pass                    # left as it is: it holds nothing


def _refuse_another_plant(earlier: Earlier, profile, out: str) -> None:
    """A resumed run directory goes on with the plant its runs were made on: a built-in profile
    whose definition changed since (``default`` in 0.2.0) would mix two plants in one loop."""
    if not earlier.runs or earlier.mismatch is None or profile is None:
        return
    now_is = json.loads(json.dumps(profile.to_dict()))
    if earlier.mismatch != now_is:
        raise ConfigError(f"--resume {out}: its runs were made on mismatch profile '{earlier.mismatch.get('name')}' "
                          f"as it was then, which differs from this topto's '{profile.name}'; start a new run "
                          f"with another --out")


def _raise_if_stopped(outcome: Outcome, out: str) -> None:
    """The method's error, naming the run directory and how to go on."""
    if outcome.error is None:
        return
    error = outcome.error
    if isinstance(error, MeasurementPending):
        raise MeasurementPending(f"{error}; then continue with: topto plan --resume {out}")
    if outcome.status == "plant-failed" and outcome.run is not None and outcome.run.stopped:
        kept = f"the {outcome.run.measurement.t.size} samples before it are kept in {out}"
        raise type(error)(f"{error} ({kept})")
    raise type(error)(f"{error} (run directory {out})")


def _baselines(config, earlier, summary, path, limits, robot, problem, plant, out, say) -> None:
    """The model-based planners of ``--baseline``, each run on the plant once (read back on resume)."""
    if not config.baselines:
        return
    summary["baselines"] = {}
    for name in config.baselines:
        if name in earlier.baselines and os.path.isdir(os.path.join(out, "baselines", name)):
            say(f"baseline {name} read back (it ran on the plant before)")
            summary["baselines"][name] = earlier.baselines[name]
        else:
            say(f"baseline {name}")
            try:
                summary["baselines"][name] = run_on_plant(name, path, limits, robot, problem.grid.shape, plant, out,
                                                           margin=config.torque_margin,
                                                           window=config.torque_filter)
            except MeasurementPending as exc:
                summary["baselines"][name] = {"pending": str(exc)}
                write_json(os.path.join(out, "summary.json"), summary)
                raise MeasurementPending(f"baseline {name}: {exc}; then continue with: "
                                         f"topto plan --resume {out}") from None
        oracle_ratio(summary, name)
        write_json(os.path.join(out, "summary.json"), summary)
