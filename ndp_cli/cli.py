"""The ``ndp`` command: a thin layer that finds the stage commands and runs them.

Each module in :mod:`ndp_cli.commands` (not starting with ``_``) exposes
``register(app)``; adding a stage means adding one module there.
"""

from __future__ import annotations

import importlib
import pkgutil

import typer

from ndp_cli import __version__, commands
from ndp_cli.commands._common import set_debug

app = typer.Typer(
    name="ndp",
    help="Data and experiment pipeline for quadrotor close-proximity flight (NDP-NMPC).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ndp {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks on errors."),
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    set_debug(debug)


for _info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
    if not _info.name.startswith("_"):
        importlib.import_module(f"{commands.__name__}.{_info.name}").register(app)


def main() -> None:
    app()
