"""The two-step method as a Python API (DESIGN.md §2); the CLI only calls it.

:func:`plan` runs both steps:

1. learn the kinematic time-optimal trajectory on the grid (no dynamic model);
2. the interaction loop: check the trajectory at the plant's control period,
   execute it, map every measured sample to its grid segment, mark states where
   a measured torque exceeds its limit, relearn from the learner's saved state,
   and repeat until a run has no violation or ``max_interactions`` runs were made.

Every run is written to the run directory as soon as it is measured, and
``summary.json`` is rewritten after each one, so what was measured is never lost.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from topto import __version__
# The options, each defined once (DEFAULT_MISMATCH: the profile of plants that take one when none is given).
from topto.app.options import (DEFAULT_MAX_INTERACTIONS, DEFAULT_MISMATCH, MAX_CONTROL_PERIOD,  # noqa: F401
                               MIN_CONTROL_PERIOD, PlanConfig, canonical_fields, check_config)
from topto.core.errors import (ConfigError, Interrupted, LearningError, MeasurementPending, PlantError, ToptoError,
                     first_line, read_text)
from topto.updates.marking import Violations, find_violations
from topto.robots.limits import resolve_limits
from topto.core.problem import build_problem
from topto.runs.checkpoint import (LEARNED_FILE, RECORD_FILE, RUN_FILE, STATE_FILE, STEP1_FILE, InteractionWriter,
                         committed_folders, drop_partial, fingerprint, load_learned, read_committed, save_learned,
                         save_state, write_run_arrays)
from topto.core.files import write_csv, write_json
from topto.runs.layout import new_run_dir, trajectory_columns
from topto.core.safety import SafetyError, check_before_execution

__all__ = ["PlanConfig", "PlanResult", "Interaction", "plan", "resolve_limits", "kinematic_peaks",
           "SafetyError", "SUMMARY_SCHEMA", "DEFAULT_MISMATCH"]

SUMMARY_SCHEMA = 2
#: Plant arguments set by topto itself, not by --plant-opt.
RESERVED_PLANT_OPTIONS = ("robot", "control_period", "seed", "mismatch", "torque_limit",
                          "velocity_limit", "run_dir")
#: The run's configuration, written before any work: what ``--resume`` reads.
PLAN_FILE = "plan.json"
#: 2: runs are committed with their learner state (topto.runs.checkpoint) and resumed from it.
PLAN_SCHEMA = 2
#: Longest trajectory, in control samples, that topto samples and sends (~28 h at 1 ms).
MAX_SAMPLES = 10 ** 8


@dataclass
class Interaction:
    """One run on the plant: the trajectory, what was measured, and what it marked.

    Attributes:
        k: Run number (0: the step-1 trajectory).
        learn: The learning result the trajectory came from.
        trajectory: The executed trajectory.
        measurement: What the plant measured.
        violations: The measurement mapped to the grid.
        marked: States this run marked (boolean ``(N, M)``), empty if none.
        plant_s: Wall time of the execution [s].
    """

    k: int
    learn: object
    trajectory: object
    measurement: object
    violations: object
    marked: np.ndarray
    plant_s: float
    #: A repeat of the previous run's trajectory (``--verify``).
    verification: bool = False
    #: Why the plant stopped or tripped during the run (None: it ran to the end).
    fault: str | None = None
    #: The plant stopped the run at the fault (else it tripped, was marked, and topto goes on).
    stopped: bool = False

    @property
    def clean(self) -> bool:
        """Ran to the end with no sample over a limit."""
        return self.violations.count == 0 and self.fault is None

    def record(self) -> dict:
        """The run's entry in ``summary.json``'s ``interactions``."""
        info = self.measurement.info
        return {
            "k": self.k,
            "T": self.learn.T,
            "violations": self.violations.count,
            "violating_segments": int(self.violations.segments.size),
            "max_torque_ratio": self.violations.peak_ratio.tolist(),
            "marked": int(np.count_nonzero(self.marked)),
            "learn_s": self.learn.learn_s,
            "episodes": self.learn.episodes,
            "learn_status": self.learn.status,
            "plant_s": self.plant_s,
            "samples": int(self.measurement.t.size),
            "tracking_error_max": info.get("tracking_error_max"),
            "tracking_error_rms": info.get("tracking_error_rms"),
            "partial": bool(info.get("partial", False)),
            "verification": self.verification,
            "fault": self.fault,
            "stopped": self.stopped,
        }


@dataclass
class PlanResult:
    """What :func:`plan` produced (the summary is what ``summary.json`` holds).

    ``learn``, ``trajectory``, ``sample`` and ``measurement`` are step 1's;
    ``interactions`` holds every run, the last one being the final trajectory's.
    """

    config: PlanConfig
    summary: dict
    run_dir: str
    robot: object
    path: object
    problem: object
    learn: object
    trajectory: object
    sample: object
    measurement: object
    interactions: list = field(default_factory=list)

    @property
    def final(self) -> Interaction | None:
        """The last run (None if nothing was executed)."""
        return self.interactions[-1] if self.interactions else None


def kinematic_peaks(sample, velocity, acceleration) -> dict[str, np.ndarray]:
    """Peak |q̇| / v and |q̈| / a per joint over the samples [-]."""
    return {"velocity": np.max(np.abs(sample.qd), axis=0) / velocity,
            "acceleration": np.max(np.abs(sample.qdd), axis=0) / acceleration}


def _path_name_and_file(config: PlanConfig, registry) -> tuple[str, str | None]:
    """A registered path name, or else a waypoint file for the ``joint`` path."""
    name = config.path
    if name not in registry.names("path") and (
            name.lower().endswith((".csv", ".json")) or os.sep in name or os.path.exists(name)):
        return "joint", name
    return name, None


def load_path(config: PlanConfig, robot, registry=None):
    """The path ``config`` names (a registered path or a waypoint file), built for ``robot``."""
    from topto.plugins import get_registry

    reg = registry or get_registry()
    name, file = _path_name_and_file(config, reg)
    return _create(reg.get("path", name), "path", name, reg, robot, **({"file": file} if file else {}))


def _plan_record(out: str, config: PlanConfig) -> dict:
    """What ``plan.json`` holds: the configuration, file names made absolute."""
    from topto.plants.mismatch import MismatchProfile

    fields = dataclasses.asdict(config)
    for key in ("robot", "path"):
        if os.path.isfile(fields[key]):
            fields[key] = os.path.abspath(fields[key])
    if isinstance(config.mismatch, MismatchProfile):
        fields["mismatch"] = {"profile": config.mismatch.to_dict()}
    elif isinstance(config.mismatch, str) and os.path.isfile(config.mismatch):
        fields["mismatch"] = os.path.abspath(config.mismatch)
    fields["out"] = os.path.abspath(out)
    if fields["grid"] is not None:
        fields["grid"] = list(fields["grid"])
    return {"schema": PLAN_SCHEMA, "topto_version": __version__, "config": fields}


def _refuse_another_run(out: str, record: dict) -> None:
    """Never mix two configurations in one run directory that already holds runs on a plant."""
    target = os.path.join(out, PLAN_FILE)
    if not os.path.isfile(target):
        return
    try:
        with open(target, encoding="utf-8") as f:
            old = json.load(f).get("config", {})
    except (OSError, ValueError, AttributeError):
        old = None
    new = json.loads(json.dumps(record["config"]))
    new.pop("out", None)               # a run directory moved elsewhere is the same run
    if isinstance(old, dict):
        old = {k: v for k, v in canonical_fields(old, target).items() if k != "out"}    # marking: update
        # A key added to PlanConfig since that run was recorded takes its default there.
        defaults = json.loads(json.dumps(dataclasses.asdict(PlanConfig())))
        old = {**{k: defaults[k] for k in new if k not in old and k in defaults}, **old}
    if old == new:
        return
    has_runs = any(os.path.isdir(os.path.join(out, d)) and os.listdir(os.path.join(out, d))
                   for d in ("interactions", "replay"))
    if has_runs:
        differ = sorted(k for k in new if old is None or old.get(k) != new[k]) if old is not None else ["all"]
        raise ConfigError(f"{out} holds runs of another configuration (differs in: {', '.join(differ)}); "
                          f"choose another --out, or continue that run with --resume {out}")


def resume_config(run_dir: str) -> PlanConfig:
    """The configuration recorded in ``run_dir`` (by an earlier ``plan``), to run it again there.

    Every stage is seeded, so the rerun repeats the recorded runs exactly; a plant
    that hands trajectories out (``replay``) reads the measurements already given and
    goes on from the first one missing.
    """
    from topto.plants.mismatch import MismatchProfile

    where = os.path.join(run_dir, PLAN_FILE)
    if not os.path.isdir(run_dir):
        raise ConfigError(f"--resume {run_dir}: no such run directory")
    text = read_text(where, "run configuration", ConfigError)
    try:
        record = json.loads(text)
        schema, fields = record["schema"], dict(record["config"])
    except (ValueError, KeyError, TypeError):
        raise ConfigError(f"--resume {run_dir}: {PLAN_FILE} is not a topto run configuration") from None
    if schema != PLAN_SCHEMA:
        raise ConfigError(f"--resume {run_dir}: written by topto {record.get('topto_version', '?')} "
                          f"(schema {schema}); this topto reads schema {PLAN_SCHEMA}")
    # Old names (``marking``, topto 0.1.0) are read as their option's (``update``).
    fields = canonical_fields(fields, f"--resume {run_dir}: {PLAN_FILE}")
    known = {f.name for f in dataclasses.fields(PlanConfig)}
    if set(fields) - known:
        raise ConfigError(f"--resume {run_dir}: unknown keys {sorted(set(fields) - known)} in {PLAN_FILE}")
    from topto.app.config import check_plan_fields

    # plan.json may have been edited by hand: a field of the wrong kind is one line here.
    check_plan_fields(fields, f"--resume {run_dir}: {PLAN_FILE}")
    if fields.get("grid") is not None:
        fields["grid"] = tuple(fields["grid"])
    if isinstance(fields.get("mismatch"), dict):
        try:
            fields["mismatch"] = MismatchProfile(**fields["mismatch"]["profile"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"--resume {run_dir}: bad mismatch profile in {PLAN_FILE} ({exc})") from None
    fields["out"] = run_dir
    return PlanConfig(**fields)


def _prepare_out(out: str | None) -> str:
    """Create the run directory before any work, so a bad --out fails at once."""
    if out is None:
        try:
            return new_run_dir()
        except OSError as exc:
            raise ConfigError(f"cannot create a run directory under runs/: {exc.strerror or exc}; "
                              f"pass --out DIR") from None
    if os.path.exists(out) and not os.path.isdir(out):
        raise ConfigError(f"--out {out} exists and is not a directory")
    try:
        os.makedirs(out, exist_ok=True)
        probe = os.path.join(out, ".topto-write-test")
        with open(probe, "w"):
            pass
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"cannot write the run directory {out}: {exc.strerror or exc}") from None
    return out


def _create(factory, kind: str, name: str, registry, *args, **kwargs):
    """Call a registered factory; a plugin's bad target or bad arguments become one line."""
    entry = registry.entry(kind, name)
    if not callable(factory):
        raise ConfigError(f"{kind} '{name}' (plugin {entry.plugin}) is not callable: {entry.target!r}")
    try:
        return _call_with_supported(factory, *args, **kwargs)
    except ToptoError:
        raise
    except (TypeError, ValueError, ArithmeticError) as exc:
        raise ConfigError(f"{kind} '{name}' (plugin {entry.plugin}) could not be created: "
                          f"{first_line(exc)}") from None


def _check_sample_count(trajectory, dof: int, period: float) -> None:
    """Refuse to sample a trajectory so long it would exhaust memory (tiny limits)."""
    from topto.core.problem import _human, available_memory

    count = trajectory.duration / period + 2
    need = count * dof * 8 * 12           # q, q̇, q̈, torques and temporaries
    if count > MAX_SAMPLES or need > available_memory() // 2:
        raise ConfigError(f"the trajectory lasts {trajectory.duration:.4g} s, {count:.3g} samples at "
                          f"{period:g} s (about {_human(need)}): are the limits far too small?")


def _keywords(factory) -> list[str] | None:
    """The keyword names ``factory`` takes, or None if it takes any (``**kwargs``, unknown)."""
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return [p.name for p in params]


def _call_with_supported(factory, *args, **kwargs):
    """Call ``factory`` with the keyword arguments it accepts (all if it takes **kwargs)."""
    accepted = _keywords(factory)
    if accepted is not None:
        kwargs = {k: v for k, v in kwargs.items() if k in accepted}
    return factory(*args, **kwargs)


def _options(factory, options: dict, what: str, name: str):
    """Reject options a factory does not take, naming them."""
    accepted = _keywords(factory)
    if accepted is None:
        return
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        known = [p for p in accepted
                 if p not in ("self", "robot", "path", *RESERVED_PLANT_OPTIONS)]
        listing = f"options: {', '.join(known)}" if known else "it takes none"
        raise ConfigError(f"{what} '{name}' has no option {', '.join(unknown)} ({listing})")


@dataclass
class _Checked:
    """What :func:`preflight` resolved."""

    path_name: str
    path_file: str | None
    path_factory: object
    learner_factory: object
    constraints_factory: object
    plant_factory: object
    marking: object
    profile: object


def preflight(config: PlanConfig, registry=None) -> _Checked:
    """Resolve every name and check every number of ``config`` before any work, so that a
    typo fails at once (``plan`` calls it first; ``topto sweep`` calls it for every case
    before any runs).

    Raises:
        ConfigError, UnknownNameError: one line naming what is wrong.
    """
    from topto.plugins import get_registry

    reg = registry or get_registry()
    path_name, path_file = _path_name_and_file(config, reg)
    path_factory = reg.get("path", path_name)
    learner_factory = reg.get("learner", config.learner)
    constraints_factory = reg.get("constraints", config.constraints)
    plant_factory = reg.get("plant", config.plant)
    marking = _create(reg.get("marking", config.marking), "marking", config.marking, reg)
    _options(learner_factory, config.learner_options, "learner", config.learner)
    _options(plant_factory, config.plant_options, "plant", config.plant)
    for key in RESERVED_PLANT_OPTIONS:
        if key in config.plant_options:
            how = "topto sets it (--out)" if key == "run_dir" else f"use --{key.replace('_', '-')}"
            raise ConfigError(f"'{key}' is not a plant option: {how}")
    takes = _keywords(plant_factory)
    takes_mismatch = takes is None or "mismatch" in takes
    if config.mismatch is not None and not takes_mismatch:
        raise ConfigError(f"plant '{config.plant}' takes no mismatch profile (it is not simulated)")
    profile = None
    if takes_mismatch:
        from topto.plants.mismatch import load_profile

        profile = load_profile(DEFAULT_MISMATCH if config.mismatch is None else config.mismatch)
    # Every number, kind, the grid's size and the baselines, from the schema (topto.app.options).
    check_config(config)
    if config.episodes is not None:
        takes = _keywords(learner_factory)
        if takes is not None and "max_episodes" not in takes:
            raise ConfigError(f"learner '{config.learner}' has no episode cap: drop --episodes")
    return _Checked(path_name, path_file, path_factory, learner_factory, constraints_factory, plant_factory,
                    marking, profile)


def plan(config: PlanConfig, *, registry=None, progress: Callable[[int, int], None] | None = None,
         stage: Callable[[str], None] | None = None,
         on_interaction: Callable[[dict], None] | None = None, resume: bool = False) -> PlanResult:
    """Run both steps and write the run directory.

    Args:
        config: What to run.
        resume: Continue the runs already in ``config.out`` (see :func:`resume_config`):
            step 1 and every complete run are read back, not done again, and the loop
            goes on from the last one with the learner's saved state and marks.
        registry: Plugin registry (default: the installed plugins).
        progress: ``progress(episodes_done, episode_cap)`` while learning.
        stage: ``stage(message)`` as each stage starts.
        on_interaction: ``on_interaction(record)`` after each run, with its
            ``summary.json`` entry.

    Raises:
        PlantError, LearningError, SafetyError: the loop stopped; the runs made so
            far are on disk and ``summary.json`` says why it stopped.
    """
    from topto.plugins import get_registry
    from topto.robots.robot import load_robot

    say = stage or (lambda msg: None)
    reg = registry or get_registry()
    checked = preflight(config, reg)
    path_name, path_file, plant_factory = checked.path_name, checked.path_file, checked.plant_factory
    learner_factory, constraints_factory = checked.learner_factory, checked.constraints_factory
    path_factory, marking, profile = checked.path_factory, checked.marking, checked.profile
    out = _prepare_out(config.out)
    lock = _lock(out)          # released when plan() ends (the file is closed with its frame)
    record = _plan_record(out, config)
    _refuse_another_run(out, record)
    complete = committed_folders(out)
    if not resume and complete:
        raise ConfigError(f"{out} holds {len(complete)} complete run(s) of this configuration: "
                          f"continue them with --resume {out}, or choose another --out")

    say(f"loading robot {config.robot}")
    robot = load_robot(config.robot, reg)
    limits = resolve_limits(robot, config.velocity, config.acceleration, config.torque)
    say(f"building path {config.path}")
    path = _create(path_factory, "path", path_name, reg, robot, **({"file": path_file} if path_file else {}))
    if path.dof != robot.dof:
        raise ConfigError(f"path {path_name} has {path.dof} joints, robot {robot.name} has {robot.dof}")
    grid = config.grid or tuple(path.default_grid)
    constraints = _create(constraints_factory, "constraints", config.constraints, reg, path,
                          velocity=limits["velocity"], acceleration=limits["acceleration"])
    say("compiling the learning kernels (numba, cached after the first run)")
    from topto.learners import _kernels

    t_warm = time.perf_counter()
    _kernels.warm_up()
    warm_s = time.perf_counter() - t_warm
    say(f"discretising the phase plane ({grid[0]}x{grid[1]})")
    problem = build_problem(constraints, *grid)

    learner_kwargs = dict(config.learner_options)
    learner_kwargs.setdefault("seed", config.seed)
    if config.episodes is not None:
        learner_kwargs.setdefault("max_episodes", config.episodes)
    learner = _create(learner_factory, "learner", config.learner, reg, **learner_kwargs)
    digest = fingerprint(problem, robot, path.derivatives(problem.grid.s)[0], limits)
    # Everything named is valid: record what --resume will run again. A resumed run keeps the
    # file it was resumed from (a newer topto refused below must not rewrite it).
    if not resume or not os.path.isfile(os.path.join(out, PLAN_FILE)):
        write_json(os.path.join(out, PLAN_FILE), record)
    try:
        return _steps(config, reg, out, robot, limits, path, path_name, path_file, constraints, problem, learner,
                      marking, profile, plant_factory, warm_s, digest, resume, say, progress, on_interaction)
    except Interrupted:
        raise
    except OSError as exc:
        # A full disk or a removed folder: every run committed before is whole on disk.
        what = exc.filename or out
        raise ConfigError(f"cannot write {what}: {exc.strerror or exc}; the complete runs are kept in {out}: "
                          f"fix it, then continue with: topto plan --resume {out}") from None
    except KeyboardInterrupt:
        # Ctrl-C anywhere else (writing step 1, opening the plant, a baseline): what is
        # complete is on disk; say where it stopped and how to go on.
        if not os.path.exists(os.path.join(out, STEP1_FILE)):
            where = "while learning step 1 (nothing ran on the plant)"
        else:
            where = f"after {len(committed_folders(out))} complete run(s) on the plant, kept in {out}"
        raise Interrupted(f"interrupted {where}; run it again with: topto plan --resume {out}") from None
    finally:
        lock.close()


def _lock(out: str):
    """Hold ``out/.topto.lock``: two processes never write one run directory at once."""
    import fcntl

    handle = open(os.path.join(out, ".topto.lock"), "a")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        raise ConfigError(f"{out} is in use by another topto process (a plan or a sweep case running); "
                          f"wait for it, or stop it first") from None
    return handle


def _steps(config, reg, out, robot, limits, path, path_name, path_file, constraints, problem, learner, marking,
           profile, plant_factory, warm_s, digest, resume, say, progress, on_interaction) -> PlanResult:
    """Step 1 (or read it back), then the loop on the plant, then the baselines."""
    runs = config.max_interactions
    earlier = _Earlier.read(out, digest, config.learner, problem, path) if resume else _Earlier()
    if earlier.step1 is not None:
        learned = earlier.step1
        say(f"step 1 read back from {STEP1_FILE}; {len(earlier.interactions)} complete run(s) on the plant")
    else:
        say(f"learning with {config.learner}")
        learned = learner.learn(problem, progress=progress)
    trajectory = learned.trajectory(problem, path)
    _check_sample_count(trajectory, robot.dof, config.control_period)
    sample = trajectory.sample(config.control_period)
    peaks = kinematic_peaks(sample, limits["velocity"], limits["acceleration"])

    summary = {
        "schema": SUMMARY_SCHEMA,
        "topto_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "robot": robot.name,
        "robot_urdf": os.path.abspath(robot.urdf_path),
        "joint_names": list(robot.joint_names),
        "path": path_name,
        "path_file": os.path.abspath(path_file) if path_file else None,   # joint paths
        "plant": config.plant,
        "plant_options": dict(config.plant_options),
        "mismatch": profile.to_dict() if profile is not None else None,
        "learner": config.learner,
        "learner_params": learner.params(),
        "marking": {"name": config.marking, **marking.params(), "torque_margin": config.torque_margin,
                    "torque_filter": config.torque_filter},
        "verify": config.verify,
        "max_interactions": runs,
        "constraints": config.constraints,
        "grid": [problem.grid.n, problem.grid.m],
        "sd_max": float(problem.grid.sd[-1]),
        "seed": config.seed,
        "control_period": config.control_period,
        "numba_warmup_s": warm_s,
        "limits": {k: v.tolist() for k, v in limits.items()},
        "step1": {
            "T": learned.T,
            "status": learned.status,
            "converged": learned.converged,
            "cap_hit": learned.cap_hit,
            "episodes": learned.episodes,
            "learn_s": learned.learn_s,
            "first_success_episode": learned.first_success_episode,
            "first_success_s": learned.first_success_s,
            "stall_resets": learned.stall_resets,
            "successes": learned.successes,
            "samples": int(sample.t.size),
            "peak_velocity_ratio": peaks["velocity"].tolist(),
            "peak_acceleration_ratio": peaks["acceleration"].tolist(),
        },
        "interactions": [step.record() for step in earlier.interactions],
        "final": None,
    }
    if earlier.step1 is None:
        save_learned(os.path.join(out, STEP1_FILE), learned, digest)
    else:
        summary["created"] = earlier.created or summary["created"]
        summary["resumed"] = earlier.resumed + [{"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                 "after_runs": len(earlier.interactions)}]
    _write_step1(out, summary, problem, path, sample, robot, constraints, learned)

    say(f"opening plant {config.plant}")
    plant_kwargs = dict(config.plant_options)
    if profile is not None:
        plant_kwargs["mismatch"] = profile
    with _create(plant_factory, "plant", config.plant, reg, robot=robot,
                 control_period=config.control_period, seed=config.seed,
                 torque_limit=limits["torque"], velocity_limit=limits["velocity"],
                 run_dir=out, **plant_kwargs) as plant:
        summary["plant_info"] = plant.describe()
        summary["plant_model_files"] = [os.path.basename(f) for f in plant.save_model(out)]
        loop = _Loop(out, summary, robot, limits, plant, config.plant, marking, on_interaction, config.verify,
                     config.torque_margin, config.torque_filter, digest)
        if earlier.interactions:
            # Seeded plants draw each run's noise from (seed, run number): go on where they were.
            getattr(plant, "continue_after", lambda runs: None)(len(earlier.interactions))
            loop.restore(earlier.interactions)
        try:
            interactions = loop.run(problem, learner, learned, path, trajectory, sample, runs, say,
                                    progress, earlier.interactions)
        except KeyboardInterrupt:
            # Ctrl-C: every complete run is on disk already; say so, and how to go on.
            done = len(summary["interactions"])
            summary["final"] = {"status": "interrupted", "interactions": done,
                                "error": "interrupted by the user (Ctrl-C)"}
            write_json(os.path.join(out, "summary.json"), summary)
            raise Interrupted(f"interrupted after {done} complete run(s) on the plant, kept in {out}; "
                              f"run it again with: topto plan --resume {out}") from None
        if config.baselines:
            summary["baselines"] = {}
            for name in config.baselines:
                if name in earlier.baselines and os.path.isdir(os.path.join(out, "baselines", name)):
                    say(f"baseline {name} read back (it ran on the plant before)")
                    summary["baselines"][name] = earlier.baselines[name]
                    _oracle_ratio(summary, name)
                    continue
                say(f"baseline {name}")
                try:
                    summary["baselines"][name] = _baseline(name, path, limits, robot, problem.grid.shape,
                                                           plant, out)
                except MeasurementPending as exc:
                    summary["baselines"][name] = {"pending": str(exc)}
                    write_json(os.path.join(out, "summary.json"), summary)
                    raise MeasurementPending(f"baseline {name}: {exc}; then continue with: "
                                             f"topto plan --resume {out}") from None
                _oracle_ratio(summary, name)
                write_json(os.path.join(out, "summary.json"), summary)
    first = interactions[0]
    return PlanResult(config, summary, out, robot, path, loop.problem, learned, trajectory, sample,
                      first.measurement, interactions)


def _oracle_ratio(summary: dict, name: str) -> None:
    """``final.T_over_oracle`` once the oracle baseline is known and the final run is clean."""
    oracle = summary["baselines"][name]
    if name == "oracle" and "T" in oracle and summary["final"].get("status") == "violation-free":
        summary["final"]["T_over_oracle"] = summary["final"]["T"] / oracle["T"]


@dataclass
class _Earlier:
    """What earlier sessions left in a run directory for ``--resume`` (empty: start afresh)."""

    #: Step 1's learning result, learner state included (None: step 1 must be learnt).
    step1: object = None
    #: The complete runs on the plant, in order, the newest with its learner state.
    interactions: list = field(default_factory=list)
    created: str | None = None
    resumed: list = field(default_factory=list)
    #: Baselines already run on the plant (not run again: each run costs robot time).
    baselines: dict = field(default_factory=dict)

    @classmethod
    def read(cls, out: str, digest: str, learner: str, problem, path) -> "_Earlier":
        """Read back ``out``; runs killed before they completed are deleted (they run again)."""
        drop_partial(out)
        folders = committed_folders(out)
        step1_file = os.path.join(out, STEP1_FILE)
        if not os.path.exists(step1_file):
            if folders:
                raise ConfigError(f"{out} holds runs but no {STEP1_FILE}: it was written by a topto without "
                                  f"resumable runs; start a new run with another --out")
            return cls()                      # killed while learning step 1: learn it again
        step1 = load_learned(step1_file, digest, learner)
        interactions = []
        for k, folder in enumerate(folders):
            newest = k == len(folders) - 1
            learned = load_learned(os.path.join(folder, LEARNED_FILE), digest, learner,
                                   os.path.join(folder, STATE_FILE) if newest else None)
            run = read_committed(folder, problem.grid.shape)
            record = run["record"]
            try:
                plant_s = float(record["plant_s"])
            except (KeyError, TypeError, ValueError):
                raise ConfigError(f"{folder}: record.json has no plant_s: the run directory was edited") from None
            interactions.append(Interaction(
                k, learned, learned.trajectory(problem, path), run["measurement"], run["violations"],
                run["marked"], plant_s, bool(record.get("verification")), record.get("fault"),
                bool(record.get("stopped"))))
        try:
            with open(os.path.join(out, "summary.json"), encoding="utf-8") as fh:
                old = json.load(fh)
            created, resumed = old.get("created"), list(old.get("resumed") or [])
            baselines = {k: v for k, v in (old.get("baselines") or {}).items()
                         if isinstance(v, dict) and v.get("executed")}
        except (OSError, ValueError, AttributeError):
            created, resumed, baselines = None, [], {}
        return cls(step1, interactions, created, resumed, baselines)


class _Loop:
    """Step 2: run, measure, mark, relearn — each run written as soon as it is measured."""

    def __init__(self, out, summary, robot, limits, plant, plant_name, marking, on_interaction, verify: int = 0,
                 margin: float = 0.0, window: int = 1, digest: str = ""):
        self.digest = digest          # the problem's fingerprint, written into each checkpoint
        self.verify, self.margin, self.window = verify, float(margin), window
        self.out, self.summary, self.robot, self.limits = out, summary, robot, limits
        self.plant, self.plant_name, self.marking = plant, plant_name, marking
        self.on_interaction = on_interaction or (lambda record: None)
        self.problem = None

    def restore(self, interactions: list[Interaction]) -> None:
        """Take the complete runs of an earlier session as this loop's own."""
        self.summary["interactions"] = [step.record() for step in interactions]
        self.summary["step1"]["execution"] = self._step1_execution(interactions[0])
        write_json(os.path.join(self.out, "summary.json"), self.summary)

    def run(self, problem, learner, learned, path, trajectory, sample, runs, say, progress, done=()):
        """Run, mark and relearn until done; ``done``: the complete runs of an earlier session."""
        self.problem = problem
        interactions: list[Interaction] = list(done)
        clean = 0                 # clean runs in a row of the current trajectory
        for step in interactions:
            clean = clean + 1 if step.clean else 0
        for step in interactions[:-1]:
            self.problem = self.problem.with_marked(step.marked)
        # A resumed loop goes on from its last complete run, at the decision that followed it.
        step = interactions[-1] if interactions else None
        k = step.k if step is not None else 0
        if step is not None:
            learned, trajectory = step.learn, step.trajectory
            sample = trajectory.sample(self.summary["control_period"])
            say(f"resuming after run {k} ({len(interactions)} complete run(s) read back)")
        while True:
            if step is None:
                say(f"run {k} on plant {self.plant_name}")
                step = self._measure(k, learned, trajectory, sample, verifying=clean > 0)
                clean = clean + 1 if step.clean else 0
                resumed = False
            else:
                resumed = True
            # A clean run is repeated --verify more times: sensor noise alone can make one clean.
            done = clean > self.verify
            last = done or k + 1 >= runs
            if step.stopped:
                if resumed and k + 1 >= runs:
                    self._finish(step, "plant-failed", step.fault)
                    raise PlantError(f"run {k} on plant '{self.plant_name}' failed: {step.fault} "
                                     f"(and it was the last of --max-interactions {runs}; {self.out})")
                if resumed:
                    # The earlier session stopped on a drive fault: run that trajectory again.
                    say(f"run {k} was stopped by the plant ({step.fault}); running its trajectory again")
                    k, step, clean = k + 1, None, 0
                    continue
                # The drives stopped the run: keep what they measured, then stop.
                interactions.append(step)
                self._record(step, trajectory, sample)
                self._finish(step, "plant-failed", step.fault)
                raise PlantError(f"run {k} on plant '{self.plant_name}' failed: {step.fault} "
                                 f"(the {step.measurement.t.size} samples before it are kept in {self.out})")
            failure = None
            if not last and not step.clean and not step.marked.any():
                try:
                    step.marked = self._marks(learned.path, step.violations)
                except ToptoError as exc:
                    failure = exc
                if resumed and step.marked.any():     # marks the earlier session could not make
                    self._remark(step)
            if not resumed:
                interactions.append(step)
                self._record(step, trajectory, sample)     # the run is kept whatever follows
            if failure is not None:
                self._finish(step, "marking-failed", str(failure))
                raise ConfigError(f"{failure} (run directory {self.out})") from None
            if last:
                self._finish(step, "violation-free" if done else "max-interactions")
                return interactions
            k += 1
            step = None
            if clean:                                  # a verification run of the same trajectory
                say(f"verifying the trajectory of run {k - clean} ({clean} of {self.verify + 1} clean)")
                continue
            marks = interactions[-1].marked
            if not marks.any():
                self._finish(interactions[-1], "marking-stuck")
                raise LearningError(f"run {k - 1} exceeded the torque limits but marking '{self.marking.name}' "
                                    f"marked no new state (run directory {self.out})")
            self.problem = self.problem.with_marked(marks)
            say(f"relearning after run {k - 1} ({int(marks.sum())} states marked)")
            failed = interactions[-1]
            try:
                learned = learner.learn(self.problem, state=learned.state, progress=progress)
            except ToptoError as exc:
                self._finish(failed, "relearn-failed", str(exc))
                raise LearningError(f"relearning after run {k - 1}: {exc} (run directory {self.out})") from None
            try:
                trajectory = learned.trajectory(self.problem, path)
                _check_sample_count(trajectory, self.robot.dof, self._gate_period())
            except (ToptoError, ValueError) as exc:
                self._finish(failed, "relearn-failed", first_line(exc))
                raise LearningError(f"relearning after run {k - 1}: {first_line(exc)} "
                                    f"(run directory {self.out})") from None
            sample = trajectory.sample(self.summary["control_period"])

    def _measure(self, k, learned, trajectory, sample, verifying: bool) -> Interaction:
        """Run ``trajectory`` on the plant and find where it went over (no marks yet)."""
        measurement, plant_s, fault = self._execute(k, trajectory, sample)
        violations = find_violations(trajectory, measurement, self.limits["torque"], margin=self.margin,
                                     window=self.window)
        if fault is not None and self._goes_on_after(fault):
            # The drive's own torque ceiling was exceeded at its last sample: a violation
            # there, even when that sample's reading (noise, bias) is just under the limit.
            over = violations.over.copy()
            over[-1] = True
            violations = Violations(violations.ratio, over, violations.segment)
        return Interaction(k, learned, trajectory, measurement, violations, np.zeros(self.problem.grid.shape, bool),
                           plant_s, verifying, None if fault is None else str(fault),
                           fault is not None and not self._goes_on_after(fault))

    def _marks(self, path, violations) -> np.ndarray:
        """The strategy's new marks, checked; the start column and the goal column are never marked."""
        marks = np.asarray(self.marking.mark(self.problem, path, violations))
        if marks.shape != self.problem.grid.shape or marks.dtype != bool:
            raise ConfigError(f"marking '{self.marking.name}' returned a {marks.dtype} array of shape "
                              f"{marks.shape}, not a boolean mask of the grid {self.problem.grid.shape}")
        marks = marks.copy()
        marks[0, :] = False
        marks[-1, :] = False
        return marks & ~self.problem.marked

    def _gate_period(self) -> float:
        """Period of the safety check: the plant's own, never coarser than 1 ms."""
        return min(self.plant.control_period, 1e-3, self.summary["control_period"])

    def _execute(self, k, trajectory, sample):
        # Never send a trajectory over a kinematic limit (DESIGN.md §1): checked at
        # the period the plant itself samples it, and never coarser than 1 ms.
        gate_period = self._gate_period()
        if gate_period == self.summary["control_period"]:
            gate = sample
        else:
            _check_sample_count(trajectory, self.robot.dof, gate_period)
            gate = trajectory.sample(gate_period)
        try:
            check_before_execution(gate, self.robot, self.limits)
        except SafetyError as exc:
            if k == 0:
                self.summary["step1"]["execution"] = {"executed": False, "refused": str(exc)}
            self._stop(f"run {k} refused: {exc}", "refused")
            raise SafetyError(f"{exc} (run directory {self.out})") from None
        t0 = time.perf_counter()
        try:
            measurement = self.plant.execute(trajectory)
        except MeasurementPending as exc:
            self._stop(f"run {k}: {exc}", "awaiting-measurement")
            raise MeasurementPending(f"run {k}: {exc}; then continue with: topto plan --resume {self.out}") from None
        except PlantError as exc:
            partial = getattr(exc, "measurement", None)
            if partial is None or partial.dof != self.robot.dof:
                self._stop(f"run {k}: {exc}", "plant-failed")
                raise PlantError(f"run {k} on plant '{self.plant_name}' failed: {exc} "
                                 f"(run directory {self.out})") from None
            return partial, time.perf_counter() - t0, exc
        except ToptoError as exc:
            self._stop(f"run {k}: {exc}", "plant-failed")
            raise PlantError(f"run {k} on plant '{self.plant_name}' failed: {exc} "
                             f"(run directory {self.out})") from None
        except (ValueError, ArithmeticError, RuntimeError) as exc:
            self._stop(f"run {k}: {first_line(exc)}", "plant-failed")
            raise PlantError(f"run {k} on plant '{self.plant_name}' failed: {first_line(exc)} "
                             f"(run directory {self.out})") from None
        plant_s = time.perf_counter() - t0
        problem = _measurement_problem(measurement, trajectory, self.robot.dof, self.plant)
        if problem:
            self._stop(f"run {k}: {problem}", "plant-failed")
            raise PlantError(f"run {k} on plant '{self.plant_name}': {problem} (run directory {self.out})")
        return measurement, plant_s, None

    def _goes_on_after(self, fault) -> bool:
        """An over-torque trip is a measurement too, when the plant was asked to go on after it."""
        return getattr(fault, "kind", None) == "over-torque" and getattr(self.plant, "on_trip", "stop") == "mark"

    def _record(self, step: Interaction, trajectory, sample):
        """Commit the run's folder (all its files, or none after a crash), then the summary."""
        names = self.robot.joint_names
        measurement = step.measurement
        writer = InteractionWriter(self.out, step.k)
        write_csv(writer.path("trajectory.csv"), trajectory_columns(sample), names)
        reference = trajectory.at(measurement.t)
        write_csv(writer.path("measurement.csv"),
                  [("t", measurement.t), ("segment", reference.segment), ("q", measurement.q),
                   ("tau", measurement.tau), ("error", reference.q - measurement.q)], names)
        self._write_marks(writer.path, step)
        save_learned(writer.path(LEARNED_FILE), step.learn, self.digest, keep_state=False)
        save_state(writer.path(STATE_FILE), step.learn, self.digest)
        record = step.record()
        write_json(writer.path(RECORD_FILE), record)
        folder = writer.commit()
        if step.k > 0:     # relearning continues from the newest state only
            stale = os.path.join(os.path.dirname(folder), f"{step.k - 1:03d}", STATE_FILE)
            if os.path.exists(stale):
                os.unlink(stale)
        self.summary["interactions"].append(record)
        if step.k == 0:
            self.summary["step1"]["execution"] = self._step1_execution(step)
            write_csv(os.path.join(self.out, "measurement_step1.csv"),
                      [("t", measurement.t), ("q", measurement.q), ("tau", measurement.tau)], names)
        write_json(os.path.join(self.out, "summary.json"), self.summary)
        self.on_interaction(record)

    def _write_marks(self, where, step: Interaction) -> None:
        """``marked.csv`` (for people) and ``run.npz`` (exact, for --resume)."""
        i, j = np.nonzero(step.marked)
        g = self.problem.grid
        write_csv(where("marked.csv"), [("i", i), ("j", j), ("s", g.s[i]), ("sd", g.sd[j])],
                  self.robot.joint_names)
        write_run_arrays(where(RUN_FILE), step.measurement, step.violations, step.marked)

    def _remark(self, step: Interaction) -> None:
        """Rewrite a complete run's marks (made on resume after the marking failed); each file atomically."""
        folder = os.path.join(self.out, "interactions", f"{step.k:03d}")
        self._write_marks(lambda name: os.path.join(folder, name), step)
        self.summary["interactions"][step.k] = step.record()

    def _step1_execution(self, step: Interaction) -> dict:
        """``summary.json``'s ``step1.execution``: what run 0 measured."""
        ratio = step.violations.peak_ratio
        return {
            "executed": True,
            "plant": self.summary.get("plant_info"),
            "samples": int(step.measurement.t.size),
            "peak_torque_ratio": ratio.tolist(),
            "max_torque_ratio": float(ratio.max()),
            "exceeded_joints": [self.robot.joint_names[j] for j in np.flatnonzero(ratio > 1.0)],
        }

    def _finish(self, step: Interaction, status: str, error: str | None = None):
        step1_T = self.summary["step1"]["T"]
        learn_s = sum(r["learn_s"] for r in self.summary["interactions"][1:])
        self.summary["final"] = {
            "status": status,
            "T": step.learn.T,
            "T_over_step1": step.learn.T / step1_T,
            "interactions": step.k + 1,
            "relearns": step.k,
            "violations": step.violations.count,
            "max_torque_ratio": step.violations.peak_ratio.tolist(),
            "marked_states": int(np.count_nonzero(self.problem.marked | step.marked)),
            "relearn_s": learn_s,
            "plant_s": sum(r["plant_s"] for r in self.summary["interactions"]),
            "error": error,
        }
        write_json(os.path.join(self.out, "summary.json"), self.summary)

    def _stop(self, error: str, status: str):
        """Record why the loop stopped before a measurement (the earlier runs stay)."""
        self.summary["final"] = {"status": status, "error": error,
                                 "interactions": len(self.summary["interactions"])}
        write_json(os.path.join(self.out, "summary.json"), self.summary)


def _baseline(name: str, path, limits, robot, grid, plant, out: str) -> dict:
    """Plan ``name`` on the nominal model, run it on the plant (through the safety gate),
    and report what the plant measured."""
    from topto.baselines import run_baseline

    try:
        dynamics = getattr(plant, "true_dynamics", lambda: None)() if name == "oracle" else None
    except AttributeError:                 # a plugin plant without a perturbation: no oracle
        dynamics = None
    try:
        result = run_baseline(name, path, limits, robot.model, tuple(grid), dynamics=dynamics)
    except ToptoError as exc:
        return {"error": first_line(exc)}
    record = {"T": result.trajectory.duration, "plan_s": result.plan_s,
              "model": "the plant's own" if name == "oracle" else "nominal",
              "model_peak_ratio": result.model_peak_ratio.tolist(), "limit_shrink": result.shrink}
    try:
        period = min(plant.control_period, 1e-3)
        _check_sample_count(result.trajectory, robot.dof, period)
        check_before_execution(result.trajectory.sample(period), robot, limits)
        measurement = plant.execute(result.trajectory)
        problem = _measurement_problem(measurement, result.trajectory, robot.dof, plant)
        if problem:
            raise PlantError(problem)
    except MeasurementPending:
        raise                              # a hand-out plant: measured like a loop run, then --resume
    except (ToptoError, ValueError, ArithmeticError, RuntimeError) as exc:
        record["executed"] = False
        record["error"] = first_line(exc)
        return record
    violations = find_violations(result.trajectory, measurement, limits["torque"])
    record.update(executed=True, violations=violations.count,
                  max_torque_ratio=violations.peak_ratio.tolist(), samples=int(measurement.t.size))
    folder = os.path.join(out, "baselines", name)
    write_csv(os.path.join(folder, "trajectory.csv"), trajectory_columns(result.trajectory.sample(1e-3)),
              robot.joint_names)
    write_csv(os.path.join(folder, "measurement.csv"),
              [("t", measurement.t), ("q", measurement.q), ("tau", measurement.tau)], robot.joint_names)
    return record


def _measurement_problem(measurement, trajectory, dof: int, plant) -> str | None:
    """What is wrong with a plant's measurement, or None (finiteness is checked by Measurement)."""
    if measurement.dof != dof:
        return f"measured {measurement.dof} joints, the robot has {dof}"
    return measurement.coverage_problem(trajectory.duration, plant.control_period,
                                        getattr(plant, "max_sample_gap", None))


def _write_step1(out, summary, problem, path, sample, robot, constraints, learned):
    from topto.core.files import atomic_write

    joint_names = robot.joint_names
    q, dq, ddq = path.derivatives(problem.grid.s)
    write_csv(os.path.join(out, "path.csv"),
              [("s", problem.grid.s), ("q", q), ("dq", dq), ("ddq", ddq)], joint_names)
    # For the figures: the maximum-velocity curve and step 1's successful episodes.
    write_csv(os.path.join(out, "mvc.csv"), [("s", problem.grid.s), ("sd", constraints.mvc(problem.grid.s))],
              joint_names)
    history = np.asarray(learned.history, dtype=float).reshape(-1, 2)
    write_csv(os.path.join(out, "learning_history.csv"), [("episode", history[:, 0]), ("T", history[:, 1])],
              joint_names)
    write_csv(os.path.join(out, "trajectory.csv"), trajectory_columns(sample), joint_names)
    atomic_write(os.path.join(out, "robot.urdf"), robot.urdf_xml)
    write_json(os.path.join(out, "summary.json"), summary)
