"""Commands that plugins add to the ``workbench`` command line.

A plugin package registers a mapping ``{group: typer.Typer}`` under the entry-point group
:data:`COMMANDS_GROUP`; every command of each Typer app joins the named group of the workbench
(``""`` the top level, ``"model"`` the ``workbench model`` commands); its sub-groups
(``app.add_typer(fe_app, name="fe")``) join too, as new command groups::

    [project.entry-points."workbench.commands"]
    my_plugin = "my_package.cli:COMMANDS"   # COMMANDS = {"model": app}

The module an entry point names is imported at start-up, so it must import nothing heavier
than typer (the commands import their libraries when they run).  A plugin whose commands fail
to load, name an unknown group or clash with an existing command is reported by ``workbench
plugins`` and left out; it never stops the workbench.
"""

from __future__ import annotations

from importlib import metadata

import typer

COMMANDS_GROUP = "workbench.commands"
#: entry point -> why its commands were left out (shown by ``workbench plugins``)
COMMAND_ERRORS: dict[str, str] = {}


def add_plugin_commands(groups: dict[str, typer.Typer]) -> None:
    """Add every registered plugin's commands to ``groups`` (group name -> Typer app)."""
    for entry in sorted(metadata.entry_points(group=COMMANDS_GROUP), key=lambda e: e.name):
        try:
            loaded = entry.load()
            problem = _add(entry.name, loaded, groups)
        except Exception as exc:  # a third party's broken import must not break the workbench
            problem = f"{exc.__class__.__name__}: {exc}"
        if problem:
            COMMAND_ERRORS[entry.name] = problem


def _add(name: str, loaded, groups: dict[str, typer.Typer]) -> str | None:
    if not isinstance(loaded, dict) or not all(isinstance(app, typer.Typer) for app in loaded.values()):
        return "must be a mapping of group name to typer.Typer"
    for group, app in loaded.items():
        if group not in groups:
            return f"unknown command group {group!r} (known: {', '.join(repr(g) for g in groups)})"
        taken = {_command_name(info) for info in groups[group].registered_commands}
        taken |= {info.name for info in groups[group].registered_groups}
        for name in [_command_name(info) for info in app.registered_commands] + [info.name for info in app.registered_groups]:
            if name in taken:
                return f"command {name!r} already exists in {group or 'workbench'!r}"
        groups[group].registered_commands.extend(app.registered_commands)
        groups[group].registered_groups.extend(app.registered_groups)
    return None


def _command_name(info) -> str:
    return info.name or info.callback.__name__.replace("_", "-")
