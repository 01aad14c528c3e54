"""The plugin module named by the ``topto`` entry point: a plant and a command."""

from topto import hookimpl


@hookimpl
def register_plants(register):
    register("replay", "topto_replay.plant:ReplayPlant",
             summary="a real robot by file exchange: trajectory out, your torque log in (--resume)")


@hookimpl
def register_commands(cli):
    from .standin import register

    register(cli)
