"""``topto.app.options``: each option of ``topto plan`` defined once, and everything derived from it."""

from __future__ import annotations

import dataclasses
import json
import re

import pytest
import typer
from typer.testing import CliRunner

from topto.app import options
from topto.app.cli import app
from topto.app.config import CONFIG_KEYS, PLAN_FIELDS, TABLES, load_config
from topto.app.options import OPTIONS, PlanConfig, check_config
from topto.core.errors import ConfigError, ToptoError

runner = CliRunner()
FIELDS = [f.name for f in dataclasses.fields(PlanConfig)]


def _plan_command():
    command = typer.main.get_command(app)
    return command.commands["plan"]


def test_every_field_has_an_option_a_cli_flag_a_toml_key_and_a_plan_json_kind():
    assert list(OPTIONS) == FIELDS
    flags = {opt: param.name for param in _plan_command().params for opt in param.opts}
    toml_keys = set(CONFIG_KEYS) | {name for names in TABLES.values() for name in names}
    for name in FIELDS:
        assert flags.get(options.flag(name)) == name, name
        assert name in toml_keys, name
        assert PLAN_FIELDS[name], name
        assert OPTIONS[name].help.endswith("."), name
    # The old names: a second flag of the same option and a TOML key.
    assert flags["--marking"] == "update" and CONFIG_KEYS["marking"] == CONFIG_KEYS["update"]


def test_the_existing_flags_keep_their_names():
    flags = {opt for param in _plan_command().params for opt in param.opts}
    for flag in ("--robot", "--path", "--plant", "--mismatch", "--learner", "--marking", "--max-interactions",
                 "--grid", "--seed", "--episodes", "--vel-limit", "--acc-limit", "--torque-limit",
                 "--control-period", "--learner-opt", "--plant-opt", "--config", "--out", "--json", "--figures",
                 "--resume", "--verify", "--torque-margin", "--torque-filter", "--baseline",
                 "--update", "--update-opt", "--torque-trip", "--on-trip"):
        assert flag in flags, flag


def test_help_shows_every_default_from_the_schema():
    result = runner.invoke(app, ["plan", "--help"], terminal_width=100)
    assert result.exit_code == 0, result.output
    text = re.sub(r"-\s+", "-", re.sub(r"\s+", " ", result.output))      # help is wrapped, at hyphens too
    for name in FIELDS:
        shown = options.shown_default(name)
        if shown is not None:
            assert f"[default: {shown}]" in text, name
        default = options.default(name)
        if isinstance(default, (int, float)) and not isinstance(default, bool) and OPTIONS[name].shown is None:
            assert shown == (f"{default:g}" if isinstance(default, float) else str(default))
    assert "[default: 0.001]" in text and "[default: 300]" in text and "[default: torque-map]" in text
    assert "[default: 3]" in text and "[default: stop]" in text


@pytest.fixture
def captured(monkeypatch):
    """``topto plan``'s PlanConfig, without running it."""
    seen = []

    class Stop(ToptoError):
        pass

    def fake_plan(config, **kwargs):
        seen.append(config)
        raise Stop("captured")

    monkeypatch.setattr("topto.app.plan.plan", fake_plan)

    def run(*args):
        result = runner.invoke(app, ["plan", *args, "--no-figures"])
        assert "captured" in result.stderr, (result.stderr, result.exception)
        return seen.pop()

    return run


def test_marking_is_an_alias_of_update_on_the_command_line(captured):
    assert captured("--marking", "paper") == captured("--update", "paper")
    assert captured("--marking", "paper").update == "paper"
    assert captured().update == "torque-map"


def test_the_new_options_reach_the_config(captured):
    config = captured("--update", "scaled", "--update-opt", "power=0.25", "--torque-trip", "2.5",
                      "--on-trip", "mark", "--constraints", "kinematic", "--baseline", "ni, toppra",
                      "--grid", "120x80", "--vel-limit", "1,2,3,4,5,6")
    assert (config.update, config.update_options, config.torque_trip, config.on_trip) == (
        "scaled", {"power": 0.25}, 2.5, "mark")
    assert config.baselines == ["ni", "toppra"] and config.grid == (120, 80)
    assert config.velocity == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]


def test_the_command_line_adds_to_the_files_tables_and_wins_over_its_values(captured, tmp_path):
    cfg = tmp_path / "cell.toml"
    cfg.write_text('update = "paper"\ntorque_trip = 4\n[update_options]\npower = 1\n[learner_options]\nepsilon = 0.3\n')
    config = captured("--config", str(cfg), "--update-opt", "x=1", "--learner-opt", "alpha=0.5",
                      "--torque-trip", "5")
    assert config.update == "paper" and config.torque_trip == 5.0
    assert config.update_options == {"power": 1, "x": 1} and config.learner_options == {"epsilon": 0.3, "alpha": 0.5}


def test_marking_is_an_alias_of_update_in_a_toml_file(tmp_path):
    old, new, both = tmp_path / "old.toml", tmp_path / "new.toml", tmp_path / "both.toml"
    old.write_text('marking = "paper"\n')
    new.write_text('update = "paper"\n')
    both.write_text('marking = "paper"\nupdate = "column"\n')
    assert load_config(str(old)) == load_config(str(new)) == {"update": "paper"}
    with pytest.raises(ConfigError, match="'marking' is the old name of 'update'"):
        load_config(str(both))


def test_toml_values_are_checked_by_kind(tmp_path):
    cfg = tmp_path / "bad.toml"
    for text, fragment in (("torque_trip = 'high'\n", "'torque_trip' has the wrong type (str; it takes a number)"),
                           ("on_trip = 1\n", "'on_trip' has the wrong type"),
                           ("update_options = 3\n", "'update_options' must be a table"),
                           ("[limits]\ntorque = [1, true]\n", "limits.torque must be a list of numbers")):
        cfg.write_text(text)
        with pytest.raises(ConfigError, match=re.escape(fragment)):
            load_config(str(cfg))


def test_a_plan_json_of_topto_0_1_0_with_marking_is_read_as_update(tmp_path):
    from topto.app.plan import resume_config
    from topto.app.plan_record import PLAN_FILE, PLAN_SCHEMA
    from topto.app.plan_record import plan_record as _plan_record
    from topto.app.plan_record import refuse_another_run as _refuse_another_run

    run = tmp_path / "run"
    run.mkdir()
    config = PlanConfig(learner="dp", update="paper", out=str(run))
    fields = _plan_record(str(run), config)["config"]
    for key in ("update", "update_options", "torque_trip", "on_trip"):        # what 0.1.0 did not write
        fields.pop(key)
    fields["marking"] = "paper"
    (run / PLAN_FILE).write_text(json.dumps({"schema": PLAN_SCHEMA, "topto_version": "0.1.0", "config": fields}))
    resumed = resume_config(str(run))
    assert resumed.update == "paper" and resumed == PlanConfig(**{**dataclasses.asdict(config), "out": str(run)})
    # The same configuration run again in that directory (which holds runs) is not "another one".
    (run / "interactions" / "0").mkdir(parents=True)
    (run / "interactions" / "0" / "f").write_text("x")
    _refuse_another_run(str(run), _plan_record(str(run), resumed))
    with pytest.raises(ConfigError, match="differs in: update"):
        _refuse_another_run(str(run), _plan_record(str(run), PlanConfig(learner="dp", update="column")))


def test_plan_json_is_written_with_update(tmp_path):
    from topto.app.plan_record import plan_record as _plan_record

    record = _plan_record(str(tmp_path), PlanConfig(marking="paper"))["config"]
    assert record["update"] == "paper" and "marking" not in record


def test_the_python_api_keeps_marking():
    config = PlanConfig(marking="paper")
    assert config.update == config.marking == "paper" and config == PlanConfig(update="paper")
    config.marking = "column"
    assert config.update == "column"
    assert "marking" not in dataclasses.asdict(config)
    assert dataclasses.replace(config, seed=1).update == "column"
    with pytest.raises(ConfigError, match="'marking' is the old name of 'update'"):
        PlanConfig(marking="paper", update="column")


@pytest.mark.parametrize("change, message", [
    ({"seed": -1}, "seed must be an integer in [0, 2^63), got -1"),
    ({"seed": True}, "seed must be an integer in [0, 2^63), got True"),
    ({"control_period": float("nan")}, "control period must be a number in [1e-05, 0.1] s, got nan"),
    ({"max_interactions": 0}, "max interactions must be an integer in [1, 100000], got 0"),
    ({"verify": 1001}, "verify must be an integer in [0, 1000], got 1001"),
    ({"torque_margin": 0.5}, "torque margin must be a number in [0, 0.5), got 0.5"),
    ({"torque_filter": 4}, "torque filter must be an odd integer in [1, 101], got 4"),
    ({"episodes": 0}, "episodes must be an integer ≥ 1, got 0"),
    ({"torque_trip": 0.5}, "torque trip must be a number in [1, 100] × the torque limit, got 0.5"),
    ({"torque_trip": float("inf")}, "torque trip must be a number in [1, 100] × the torque limit, got inf"),
    ({"on_trip": "ignore"}, "on trip must be stop or mark, got 'ignore'"),
    ({"update": 5}, "update must be a name, got 5"),
    ({"update_options": [1]}, "update_options must be a table, got [1]"),
    ({"grid": (3, 2.0)}, "grid must be two integers N x M, got (3, 2.0)"),
    ({"baselines": "ni"}, "baselines must be a list of names, got 'ni'"),
    ({"baselines": ["nope"]},
     "unknown baseline nope (known: ni, toppra, copp, copp-jerk, dp-torque, oracle, oracle-verified, oracle-grid)"),
])
def test_check_config_names_the_option_and_the_bad_value(change, message):
    with pytest.raises(ConfigError) as info:
        check_config(PlanConfig(**change))
    assert str(info.value) == message


def test_the_defaults_pass_their_own_checks():
    check_config(PlanConfig())
    check_config(PlanConfig(grid=(120, 80), episodes=1, torque_trip=1, on_trip="mark", baselines=["ni"]))


def test_a_sweep_takes_update_and_marking_as_axes(tmp_path):
    from topto.app.sweep import load_sweep

    for key in ("update", "marking"):
        file = tmp_path / f"{key}.toml"
        file.write_text(f'[axes]\n{key} = ["transition", "paper"]\n[fixed]\nlearner = "dp"\ngrid = "120x80"\n')
        sweep = load_sweep(str(file))
        assert [PlanConfig(**c).update for c in sweep.cases] == ["transition", "paper"]
    both = tmp_path / "both.toml"
    both.write_text('[axes]\nmarking = ["paper"]\n[fixed]\nupdate = "column"\n')
    with pytest.raises(ConfigError, match="case 1: 'marking' is the old name of 'update'"):
        load_sweep(str(both))
