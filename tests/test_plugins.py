"""The plugin registry: built-ins, third-party registration, misspelt hooks, unknown names."""

from __future__ import annotations

import types

import pytest
from typer.testing import CliRunner

from topto import hookimpl
from topto.app.cli import app
from topto.core.errors import BackendMissingError, UnknownNameError
from topto.plugins import Registry


def test_builtins_are_registered():
    reg = Registry.from_entry_points(autoload=False)
    assert {"pinocchio"} <= set(reg.names("plant"))
    assert {"line", "cosine", "joint"} <= set(reg.names("path"))
    assert {"topto-sarsa", "sarsa", "dp"} <= set(reg.names("learner"))
    assert {"topto6", "iiwa", "panda"} <= set(reg.names("robot"))
    assert reg.names("constraints") == ["kinematic"]
    assert reg.entry("plant", "pinocchio").plugin == "topto"


def test_unknown_name_suggests_the_closest():
    reg = Registry.from_entry_points(autoload=False)
    with pytest.raises(UnknownNameError, match="did you mean 'topto-sarsa'") as info:
        reg.get("learner", "topto_sarsa")
    assert isinstance(info.value, KeyError)


def test_third_party_plugin_registers_lazily():
    plugin = types.ModuleType("my_plugin")

    @hookimpl
    def register_plants(register):
        register("ghost", "no_such_module_for_topto:Plant", summary="backend not installed")

    plugin.register_plants = register_plants
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "my-plugin", "1.2.3")
    assert reg.entry("plant", "ghost").plugin == "my-plugin"
    assert reg.plugins["my-plugin"].registers == {"plant": ["ghost"]}
    # The missing backend breaks only its own entry, when used.
    with pytest.raises(BackendMissingError, match="plant 'ghost' .*my-plugin"):
        reg.get("plant", "ghost")
    assert reg.get("plant", "pinocchio").__name__ == "PinocchioPlant"


def test_misspelt_hook_is_reported_not_ignored():
    plugin = types.ModuleType("typo_plugin")

    @hookimpl
    def register_plant(register):  # missing "s": not a hook of topto
        register("x", "y:z")

    plugin.register_plant = register_plant
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "typo", "0.1")
    assert "register_plant" in reg.plugins["typo"].error
    assert "x" not in reg.names("plant")


def test_duplicate_names_are_refused():
    plugin = types.ModuleType("dup")

    @hookimpl
    def register_learners(register):
        register("dp", "somewhere:Else")

    plugin.register_learners = register_learners
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "dup", "0.1")
    assert "registered by both topto and dup" in reg.plugins["dup"].error
    assert reg.entry("learner", "dp").plugin == "topto"


def test_plugins_command_lists_versions_and_names():
    result = CliRunner().invoke(app, ["plugins", "--json"])
    assert result.exit_code == 0, result.output
    import json

    rows = {r["name"]: r for r in json.loads(result.stdout)}
    assert rows["topto"]["version"] == __import__("topto").__version__
    assert "topto-sarsa" in rows["topto"]["registers"]["learner"]


def test_installed_example_plugin_is_discovered_end_to_end(monkeypatch, tmp_path):
    pytest.importorskip("topto_greedy", reason="plugins/topto-greedy is not installed "
                                               "(pip install -e plugins/topto-greedy)")
    from topto import plugins

    reg = Registry.from_entry_points(autoload=True)
    assert reg.entry("learner", "greedy").plugin == "greedy"
    assert reg.plugins["greedy"].version == "0.1.0"
    # Disabled autoload keeps third-party plugins out.
    assert "greedy" not in Registry.from_entry_points(autoload=False).names("learner")
    monkeypatch.delenv(plugins.DISABLE_AUTOLOAD_ENV, raising=False)
    monkeypatch.setattr(plugins.registry, "_REGISTRY", None)
    import json

    listed = CliRunner().invoke(app, ["plugins", "--json"])
    assert "greedy" in {r["name"] for r in json.loads(listed.stdout)}
    result = CliRunner().invoke(app, ["plan", "--learner", "greedy", "--out", str(tmp_path / "g"), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["learner"] == "greedy" and summary["step1"]["T"] > 0
    monkeypatch.setattr(plugins.registry, "_REGISTRY", None)


def test_readme_registry_table_is_current():
    """The README's table of names is generated from the registry; regenerate it when this fails."""
    from pathlib import Path

    from topto.plugins import registry_markdown

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    current = readme.split("<!-- registry:start -->\n")[1].split("\n<!-- registry:end -->")[0]
    assert current == registry_markdown(Registry.from_entry_points(autoload=False))


def test_plugin_adds_a_cli_command():
    import typer

    plugin = types.ModuleType("cmd_plugin")

    @hookimpl
    def register_commands(cli):
        @cli.command("cell-check")
        def cell_check(name: str = "cell-1"):
            """A command contributed by a plugin."""
            print(f"checked {name}")

    plugin.register_commands = register_commands
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "cmd-plugin")
    cli = typer.Typer()

    @cli.command()
    def base():
        pass

    reg.add_commands(cli)
    result = CliRunner().invoke(cli, ["cell-check", "--name", "x"])
    assert result.exit_code == 0 and "checked x" in result.stdout


def test_builtins_keep_their_names_and_failing_commands_are_recorded():
    plugin = types.ModuleType("greedy_names")

    @hookimpl
    def register_paths(register):
        register("line", "somewhere:else")          # a built-in name: refused

    @hookimpl
    def register_commands(cli):
        raise RuntimeError("broken plugin")

    plugin.register_paths = register_paths
    plugin.register_commands = register_commands
    reg = Registry.from_entry_points(autoload=False)
    reg.add_plugin(plugin, "takeover")
    assert reg.entry("path", "line").plugin == "topto"
    assert {"cosine", "joint"} <= set(reg.names("path"))
    import typer

    reg.add_commands(typer.Typer())                 # does not raise
    assert "register_commands failed: RuntimeError: broken plugin" in reg.plugins["takeover"].error


def test_every_plugin_the_readme_installs_is_discovered_by_topto_plugins():
    """The README's test command installs the plugins in plugins/; each must be listed, and ok.

    Skipped outside CI when they are not installed; in CI (CI=true) a missing one fails."""
    import json
    import os
    import re
    import subprocess
    import sys

    root = os.path.join(os.path.dirname(__file__), os.pardir)
    readme = open(os.path.join(root, "README.md"), encoding="utf-8").read()
    folders = re.findall(r"-e plugins/([\w-]+)", readme.split("## Quick start")[1].split("##")[0])
    assert sorted(folders) == sorted(d for d in os.listdir(os.path.join(root, "plugins"))
                                     if os.path.isfile(os.path.join(root, "plugins", d, "pyproject.toml")))
    env = {k: v for k, v in os.environ.items() if k != "TOPTO_DISABLE_PLUGIN_AUTOLOAD"}
    proc = subprocess.run([sys.executable, "-m", "topto.app.cli", "plugins", "--json"], capture_output=True,
                          text=True, env=env)
    rows = {r["name"]: r for r in json.loads(proc.stdout)}
    import importlib.metadata as md

    for folder in folders:
        try:
            dist = md.distribution(folder)
        except md.PackageNotFoundError:
            if os.environ.get("CI", "").lower() == "true":
                raise AssertionError(f"{folder} is not installed, though the README's test command "
                                     f"installs it") from None
            pytest.skip(f"{folder} is not installed (pip install -e plugins/{folder})")
        names = [ep.name for ep in dist.entry_points if ep.group == "topto"]
        assert names, folder
        for name in names:
            assert name in rows and rows[name]["error"] is None, (folder, rows.get(name))
