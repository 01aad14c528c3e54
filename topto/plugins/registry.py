"""Plugin loading (pluggy) and the registry of named plants, paths, learners…

Built-ins and third-party plugins are found the same way, through the ``topto``
entry-point group. ``TOPTO_DISABLE_PLUGIN_AUTOLOAD=1`` skips third-party entry
points (tests use it to get the built-ins only). A plugin that fails to import
is recorded with its error and the others still load.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
from dataclasses import dataclass, field
from typing import Any

import pluggy

from topto.core.errors import BackendMissingError, ConfigError, UnknownNameError, first_line
from topto.plugins import hookspecs

__all__ = ["Registry", "Entry", "PluginInfo", "get_registry", "registry_markdown", "KINDS",
           "DISABLE_AUTOLOAD_ENV"]

DISABLE_AUTOLOAD_ENV = "TOPTO_DISABLE_PLUGIN_AUTOLOAD"
#: Kind name → hook that registers it.
KINDS = {
    "plant": "register_plants",
    "path": "register_paths",
    "learner": "register_learners",
    "constraints": "register_constraints",
    "update": "register_updates",
    "robot": "register_robots",
}

#: Hooks of earlier releases, still honoured: hook → the kind it registers.
LEGACY_HOOKS = {"register_markings": "update"}


@dataclass(frozen=True)
class Entry:
    """One registered name.

    Attributes:
        kind: ``plant``, ``path``, ``learner``, ``constraints``, ``update`` or ``robot``.
        name: The name users type.
        target: ``"module:attribute"`` (imported on first use) or the object.
        plugin: Name of the plugin that registered it.
        summary: One line for listings.
    """

    kind: str
    name: str
    target: Any
    plugin: str
    summary: str = ""

    def load(self) -> Any:
        """The registered object, importing its module if needed."""
        if not isinstance(self.target, str):
            return self.target
        module, _, attr = self.target.partition(":")
        try:
            obj = importlib.import_module(module)
        except ImportError as exc:
            raise BackendMissingError(
                f"{self.kind} '{self.name}' (plugin {self.plugin}) cannot be used: {exc}") from None
        except Exception as exc:  # the plugin's module itself is broken
            raise ConfigError(f"{self.kind} '{self.name}' (plugin {self.plugin}): importing {module} "
                              f"failed: {_one_line(exc)}") from None
        for part in attr.split(".") if attr else ():
            try:
                obj = getattr(obj, part)
            except AttributeError:
                raise ConfigError(f"{self.kind} '{self.name}' (plugin {self.plugin}): "
                                  f"{self.target} does not exist") from None
        return obj


@dataclass
class PluginInfo:
    """A loaded (or failed) plugin, for ``topto plugins``."""

    name: str
    version: str
    registers: dict[str, list[str]] = field(default_factory=dict)
    hooks: list[str] = field(default_factory=list)
    error: str | None = None


class Registry:
    """Names of every kind, filled by the plugins' ``register_*`` hooks."""

    def __init__(self, plugin_manager: pluggy.PluginManager | None = None):
        self.pm = plugin_manager or pluggy.PluginManager(hookspecs.PROJECT)
        self.pm.add_hookspecs(hookspecs)
        self.entries: dict[str, dict[str, Entry]] = {kind: {} for kind in KINDS}
        self.plugins: dict[str, PluginInfo] = {}

    # Loading ------------------------------------------------------------------
    @classmethod
    def from_entry_points(cls, autoload: bool | None = None) -> "Registry":
        """A registry of the built-ins and (unless disabled) every installed plugin."""
        if autoload is None:
            autoload = os.environ.get(DISABLE_AUTOLOAD_ENV, "").strip().lower() in ("", "0", "false", "no")
        reg = cls()
        # Built-ins first: a third-party plugin cannot take their names.
        from topto import __version__
        reg.add_plugin(_builtins(), "topto", __version__)
        for ep in importlib.metadata.entry_points(group=hookspecs.PROJECT):
            dist = getattr(ep, "dist", None)
            builtin = ep.value.split(":")[0] == BUILTIN_PLUGIN
            if not autoload and not builtin:
                continue
            if reg.pm.has_plugin(ep.name) or (builtin and reg.pm.is_registered(_builtins())):
                continue
            version = dist.version if dist is not None else "?"
            try:
                plugin = ep.load()
            except (Exception, SystemExit) as exc:  # any import-time failure of a plugin
                reg.plugins[ep.name] = PluginInfo(ep.name, version, error=_one_line(exc))
                continue
            reg.add_plugin(plugin, ep.name, version)
        reg.pm.check_pending()
        return reg

    def add_plugin(self, plugin: Any, name: str, version: str = "?") -> None:
        """Register a plugin object and collect what it registers."""
        try:
            self.pm.register(plugin, name=name)
            self.pm.check_pending()
        except pluggy.PluginValidationError as exc:
            if self.pm.has_plugin(name):
                self.pm.unregister(name=name)
            self.plugins[name] = PluginInfo(name, version, error=_one_line(exc))
            return
        info = PluginInfo(name, version)
        self.plugins[name] = info
        info.hooks = sorted(hc.name for hc in (self.pm.get_hookcallers(plugin) or []))
        for kind, hook in (*KINDS.items(), *((k, h) for h, k in LEGACY_HOOKS.items())):
            caller = getattr(self.pm.hook, hook)
            for impl in caller.get_hookimpls():
                if impl.plugin is not plugin:
                    continue
                try:
                    impl.function(**{arg: self._register_callback(kind, name)
                                     for arg in impl.argnames})
                except (Exception, SystemExit) as exc:
                    info.error = f"{hook} failed: {_one_line(exc)}"

    def _register_callback(self, kind: str, plugin_name: str):
        def register(name_or_spec, target=None, summary: str = ""):
            if kind == "robot":
                spec = target if target is not None else name_or_spec
                name = name_or_spec if target is not None else spec.name
                summary = summary or getattr(spec, "summary", "")
                target = spec
            else:
                name = name_or_spec
                if target is None:
                    raise ConfigError(f"plugin {plugin_name}: {kind} '{name}' registered without a target")
            if not isinstance(name, str) or not name.strip():
                raise ConfigError(f"plugin {plugin_name}: a {kind} name must be a non-empty string, got {name!r}")
            table = self.entries[kind]
            if name in table:
                raise ConfigError(f"{kind} '{name}' is registered by both {table[name].plugin} and {plugin_name}")
            table[name] = Entry(kind, name, target, plugin_name, summary)
            self.plugins[plugin_name].registers.setdefault(kind, []).append(name)
        return register

    # Look-up --------------------------------------------------------------------
    def names(self, kind: str) -> list[str]:
        return sorted(self.entries[kind])

    def entry(self, kind: str, name: str) -> Entry:
        try:
            return self.entries[kind][name]
        except KeyError:
            raise UnknownNameError(kind, name, self.names(kind), self._failed_note(name)) from None

    def _failed_note(self, name: str) -> str:
        """The plugins that failed to load, for an unknown name: a broken plugin registers
        nothing, so the name the user typed may be one of its (one line)."""
        failed = {p.name: p.error for p in self.plugins.values() if p.error and not p.registers}
        if not failed:
            return ""
        if name in failed:  # the plugin is named like what it registers (q-learning, replay, …)
            failed = {name: failed[name]}
        which = "; ".join(f"plugin {plugin} failed to load: {error}" for plugin, error in sorted(failed.items()))
        return f"{which} (see topto plugins)"

    def get(self, kind: str, name: str) -> Any:
        """The object registered as ``name`` (a factory, or a RobotSpec)."""
        return self.entry(kind, name).load()

    def add_commands(self, cli) -> None:
        """Let plugins add CLI commands (a Typer app); a plugin that fails is recorded, the others
        go on. The commands each adds are listed under its ``registers["command"]``."""
        for impl in self.pm.hook.register_commands.get_hookimpls():
            info = self.plugins.get(impl.plugin_name)
            before = len(getattr(cli, "registered_commands", []))
            try:
                impl.function(cli=cli)
            except (Exception, SystemExit) as exc:
                if info is not None:
                    info.error = f"register_commands failed: {_one_line(exc)}"
                continue
            added = [c.name or c.callback.__name__.replace("_", "-")
                     for c in getattr(cli, "registered_commands", [])[before:] if c.name or c.callback]
            if info is not None and added:
                known = info.registers.setdefault("command", [])
                known.extend(name for name in added if name not in known)


def registry_markdown(registry: Registry) -> str:
    """A markdown table of every registered name (the README's is generated by this)."""
    lines = ["| kind | name | plugin | what |", "|---|---|---|---|"]
    for kind in KINDS:
        for name in registry.names(kind):
            e = registry.entry(kind, name)
            lines.append(f"| {kind} | `{name}` | {e.plugin} | {e.summary} |")
    return "\n".join(lines)


#: topto's own plugin, loaded by name like any other (it registers the CLI commands of the
#: app layer, so the registry must not import it).
BUILTIN_PLUGIN = "topto.app.builtins"


def _builtins():
    return importlib.import_module(BUILTIN_PLUGIN)


def _one_line(exc: BaseException) -> str:
    """``Type: first line`` of an exception, for a plugin's error column."""
    text = str(exc).strip()
    return f"{type(exc).__name__}: {first_line(exc)}" if text else type(exc).__name__


_REGISTRY: Registry | None = None


def get_registry(refresh: bool = False) -> Registry:
    """The process-wide registry (built on first use)."""
    global _REGISTRY
    if _REGISTRY is None or refresh:
        _REGISTRY = Registry.from_entry_points()
    return _REGISTRY
