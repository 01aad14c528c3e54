"""The one hookspec module of topto: what a plugin can register.

A plugin is a module (or object) with functions marked ``@hookimpl``, found
through the ``topto`` entry-point group. Each hook receives a ``register``
callback; a plugin calls it once per thing it adds::

    from topto import hookimpl

    @hookimpl
    def register_plants(register):
        register("my-robot", "my_package.plant:MyRobotPlant", summary="my cell's arm")

The target is a ``"module:attribute"`` string, imported only when the name is
used (so a missing backend breaks only its own entry), or the object itself.
What each kind of target must be called with:

- plant: a :class:`topto.plants.base.Plant` subclass, created with
  ``cls.from_context(context, **options)`` (a :class:`topto.plants.context.PlantContext`),
  or any ``factory(context, **options) -> Plant``
- path: ``factory(robot, **options) -> Path``
- learner: ``factory(**params) -> Learner`` (``seed`` and ``max_episodes`` are passed
  when the Learner subclass declares ``seeded`` / ``episode_cap``; always to a function)
- constraints: ``factory(path, *, velocity, acceleration, **options) -> ConstraintSet``
- marking: ``factory(**options) -> MarkingStrategy`` (:mod:`topto.updates.marking`)
- robot: a :class:`topto.robots.RobotSpec` (``register(spec)``, or ``register(name, spec)``)
"""

from __future__ import annotations

import pluggy

__all__ = ["hookspec", "hookimpl", "PROJECT"]

PROJECT = "topto"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def register_plants(register):
    """Register plants: ``register(name, target, summary="")``."""


@hookspec
def register_paths(register):
    """Register paths: ``register(name, target, summary="")``."""


@hookspec
def register_learners(register):
    """Register learners: ``register(name, target, summary="")``."""


@hookspec
def register_constraints(register):
    """Register constraint sets: ``register(name, target, summary="")``."""


@hookspec
def register_updates(register):
    """Register step-2 updates: ``register(name, target, summary="")``; the target is called
    with the update's options (``--update-opt``) and returns a :class:`topto.updates.base.Update`."""


@hookspec
def register_markings(register):
    """Earlier name of :func:`register_updates` (marking strategies are updates); still honoured."""


@hookspec
def register_robots(register):
    """Register robot descriptions: ``register(spec)`` with a ``RobotSpec``."""


@hookspec
def register_commands(cli):
    """Add commands to the ``topto`` command line (a ``typer.Typer`` app)."""
