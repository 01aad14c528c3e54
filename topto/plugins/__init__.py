"""Plugins: the hookspecs, the registry of named plants, paths, learners, updates and robots,
and topto's own built-in plugin."""

from topto.plugins.registry import (
                                    DISABLE_AUTOLOAD_ENV,
                                    KINDS,
                                    Entry,
                                    PluginInfo,
                                    Registry,
                                    get_registry,
                                    registry_markdown,
)

__all__ = ["Registry", "Entry", "PluginInfo", "get_registry", "registry_markdown", "KINDS",
           "DISABLE_AUTOLOAD_ENV"]
