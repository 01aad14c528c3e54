"""``plan.json``: the configuration of a run directory, written before any work; what ``--resume`` reads."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

from topto import __version__
from topto.app.options import DEFAULT_MISMATCH, PlanConfig, canonical_fields
from topto.core.errors import ConfigError, read_text
from topto.runs.summary import SUMMARY_SCHEMA, now

__all__ = ["PLAN_FILE", "PLAN_SCHEMA", "plan_record", "config_digest", "refuse_another_run", "resume_config"]

#: The run's configuration, written before any work: what ``--resume`` reads.
PLAN_FILE = "plan.json"
#: 2: runs are committed with their learner state (topto.runs.checkpoint) and resumed from it.
PLAN_SCHEMA = 2


def plan_record(out: str, config: PlanConfig, takes_mismatch: bool = False) -> dict:
    """What ``plan.json`` holds: the configuration, file names made absolute, and the mismatch
    profile a plant that takes one runs on by name (``default`` when none was given)."""
    from topto.plants.mismatch import MismatchProfile

    fields = dataclasses.asdict(config)
    for key in ("robot", "path"):
        if os.path.isfile(fields[key]):
            fields[key] = os.path.abspath(fields[key])
    if config.mismatch is None and takes_mismatch:      # what the plant was given, by name
        fields["mismatch"] = DEFAULT_MISMATCH
    elif isinstance(config.mismatch, MismatchProfile):
        fields["mismatch"] = {"profile": config.mismatch.to_dict()}
    elif isinstance(config.mismatch, str) and os.path.isfile(config.mismatch):
        fields["mismatch"] = os.path.abspath(config.mismatch)
    fields["out"] = os.path.abspath(out)
    if fields["grid"] is not None:
        fields["grid"] = list(fields["grid"])
    return {"schema": PLAN_SCHEMA, "topto_version": __version__, "config": fields,
            "config_digest": config_digest(fields)}


def config_digest(fields: dict) -> str:
    """A digest of a run's configuration as ``plan.json`` records it (``out`` aside: a run directory
    moved elsewhere is the same run), so that a hand-edited ``plan.json`` is refused on ``--resume``."""
    kept = {k: v for k, v in fields.items() if k != "out"}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, default=str).encode("utf-8")).hexdigest()


def refuse_another_run(out: str, record: dict) -> None:
    """Never mix two configurations in one run directory that already holds runs on a plant."""
    target = os.path.join(out, PLAN_FILE)
    if not os.path.isfile(target):
        return
    try:
        with open(target, encoding="utf-8") as f:
            old = json.load(f).get("config", {})
    except (OSError, ValueError, AttributeError, RecursionError):
        old = None
    new = json.loads(json.dumps(record["config"]))
    new.pop("out", None)               # a run directory moved elsewhere is the same run
    if isinstance(old, dict):
        old = {k: v for k, v in canonical_fields(old, target).items() if k != "out"}    # marking: update
        # A key added to PlanConfig since that run was recorded takes its default there.
        defaults = json.loads(json.dumps(dataclasses.asdict(PlanConfig())))
        old = {**{k: defaults[k] for k in new if k not in old and k in defaults}, **old}
        if old.get("mismatch") is None and new.get("mismatch") == DEFAULT_MISMATCH:
            old["mismatch"] = DEFAULT_MISMATCH  # recorded before plan.json named the default
    if old == new:
        return
    has_runs = any(os.path.isdir(os.path.join(out, d)) and os.listdir(os.path.join(out, d))
                   for d in ("interactions", "replay"))
    if has_runs:
        differ = sorted(k for k in new if old is None or old.get(k) != new[k]) if old is not None else ["all"]
        raise ConfigError(f"{out} holds runs of another configuration (differs in: {', '.join(differ)}); "
                          f"choose another --out, or continue that run with --resume {out}")


def _written_since_digests(version) -> bool:
    """A ``topto_version`` of 0.2 or later (the records with a configuration digest); a record
    that names no version is read field by field, as the oldest ones are."""
    if version is None:
        return False
    parts = str(version).split(".")[:2]
    try:
        return tuple(int(p) for p in parts) >= (0, 2)
    except ValueError:
        return True         # an unreadable version: not one of the old releases either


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
    except (ValueError, KeyError, TypeError, RecursionError):
        raise ConfigError(f"--resume {run_dir}: {PLAN_FILE} is not a topto run configuration") from None
    if schema != PLAN_SCHEMA:
        raise ConfigError(f"--resume {run_dir}: written by topto {record.get('topto_version', '?')} "
                          f"(schema {schema}); this topto reads schema {PLAN_SCHEMA}")
    # Written by topto 0.2 and later: the configuration must be the one the runs were made with,
    # and a record of this topto without its digest is one whose digest was taken out.
    if "config_digest" not in record and _written_since_digests(record.get("topto_version")):
        raise ConfigError(f"--resume {run_dir}: {PLAN_FILE} has no configuration digest, which topto "
                          f"{record.get('topto_version')} writes: it was edited after the run started; start a "
                          f"new run with another --out")
    if "config_digest" in record and record["config_digest"] != config_digest(fields):
        raise ConfigError(f"--resume {run_dir}: {PLAN_FILE} was edited after the run started (its configuration "
                          f"no longer matches its digest); continue with the recorded configuration, or start a "
                          f"new run with another --out")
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


def summary_header(config: PlanConfig, robot, path_name: str, path_file: str | None, profile, learner, update,
                   problem, warm_s: float, limits: dict) -> dict:
    """``summary.json`` before step 1: the configuration as resolved (step 1 and the runs follow)."""
    return {
        "schema": SUMMARY_SCHEMA,
        "topto_version": __version__,
        "created": now(),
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
        "marking": {"name": config.update, **update.params(), "torque_margin": config.torque_margin,
                    "torque_filter": config.torque_filter},
        "verify": config.verify,
        "max_interactions": config.max_interactions,
        "constraints": config.constraints,
        "grid": [problem.grid.n, problem.grid.m],
        "sd_max": float(problem.grid.sd[-1]),
        "boundary_velocity": list(problem.boundary),
        "seed": config.seed,
        "control_period": config.control_period,
        "numba_warmup_s": warm_s,
        "limits": {k: v.tolist() for k, v in limits.items()},
        "step1": None,
        "interactions": [],
        "final": None,
    }
