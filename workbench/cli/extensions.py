"""Commands that plugins add to the ``workbench`` command line.

A plugin package registers a mapping ``{group: typer.Typer}`` under the entry-point group
:data:`COMMANDS_GROUP`; every command of each Typer app joins the named group of the workbench
(``""`` the top level, ``"model"`` the ``workbench model`` commands); its sub-groups
(``app.add_typer(fe_app, name="fe")``) join too, as new command groups::

    [project.entry-points."workbench.commands"]
    my_plugin = "my_package.cli:COMMANDS"   # COMMANDS = {"model": app}

Plugins are loaded the first time a group is asked for a command it does not have or for its
list of commands, so ``workbench reconstruct ...`` never imports them.  The module an entry
point names must import nothing heavier than typer (the commands import their libraries when
they run).  A plugin whose commands fail to load, name an unknown group or clash with an
existing command is reported by ``workbench plugins`` and left out; it never stops the
workbench.
"""

from __future__ import annotations

from importlib import metadata

import typer
import typer.core
import typer.main

COMMANDS_GROUP = "workbench.commands"
#: entry point -> why its commands were left out (shown by ``workbench plugins``)
COMMAND_ERRORS: dict[str, str] = {}
#: group name -> the workbench's own Typer app of that group
_GROUPS: dict[str, typer.Typer] = {}
_loaded: dict[str, list[typer.Typer]] | None = None


def register_command_groups(groups: dict[str, typer.Typer]) -> None:
    """Declare the workbench's command groups (group name -> its Typer app) plugins may join."""
    _GROUPS.update(groups)


def plugin_commands() -> dict[str, list[typer.Typer]]:
    """The accepted plugins' Typer apps per group, loading the entry points on the first call.

    A plugin is accepted whole or not at all; why one was left out goes to :data:`COMMAND_ERRORS`.
    """
    global _loaded
    if _loaded is None:
        _loaded = {group: [] for group in _GROUPS}
        taken = {group: _names(app) for group, app in _GROUPS.items()}
        for entry in sorted(metadata.entry_points(group=COMMANDS_GROUP), key=lambda e: e.name):
            try:
                loaded = entry.load()
                problem = _problem(loaded, taken)
            except Exception as exc:  # a third party's broken import must not break the workbench
                problem = f"{exc.__class__.__name__}: {exc}"
            if problem:
                COMMAND_ERRORS[entry.name] = problem
                continue
            for group, app in loaded.items():
                _loaded[group].append(app)
                taken[group] |= _names(app)
    return _loaded


def plugin_command_group(group: str) -> type[typer.core.TyperGroup]:
    """The click group class (``typer.Typer(cls=...)``) of workbench group ``group``: it adds
    the plugins' commands for that group when it is first asked for one it lacks or for its list."""

    class PluginCommandGroup(typer.core.TyperGroup):
        def list_commands(self, ctx):
            self._add_plugin_commands()
            return super().list_commands(ctx)

        def get_command(self, ctx, name):
            found = super().get_command(ctx, name)
            if found is None and self._add_plugin_commands():
                found = super().get_command(ctx, name)
            return found

        def _add_plugin_commands(self) -> bool:
            """Add the plugins' commands once; whether this call added them."""
            if getattr(self, "_plugins_added", False):
                return False
            self._plugins_added = True
            for app in plugin_commands().get(group, []):
                for command in typer.main.get_group(app).commands.values():
                    self.add_command(command)
            return True

    PluginCommandGroup.__name__ = PluginCommandGroup.__qualname__ = f"PluginCommandGroup[{group or 'workbench'}]"
    return PluginCommandGroup


def _problem(loaded, taken: dict[str, set[str]]) -> str | None:
    if not isinstance(loaded, dict) or not all(isinstance(app, typer.Typer) for app in loaded.values()):
        return "must be a mapping of group name to typer.Typer"
    for group, app in loaded.items():
        if group not in taken:
            return f"unknown command group {group!r} (known: {', '.join(repr(g) for g in taken)})"
        clash = sorted(_names(app) & taken[group])
        if clash:
            return f"command {clash[0]!r} already exists in {group or 'workbench'!r}"
    return None


def _names(app: typer.Typer) -> set[str]:
    """The names of the commands and sub-groups of a Typer app."""
    commands = {info.name or info.callback.__name__.replace("_", "-") for info in app.registered_commands}
    return commands | {info.name for info in app.registered_groups}
