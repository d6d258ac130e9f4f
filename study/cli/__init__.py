"""The ``acstudy`` command line: typer's app, each command group in a module of its own.

    common.py    option types, the one-line failure, configuration and output checks
    errors.py    click's usage errors as one line (the app's group class)
    simulate.py  simulate, config
    batch.py     sample, run, report, study
    analyses.py  bench, table2, table1, sweep, plant-map
    model.py     oracle, mismatch, identify
    bound.py     bound
    tune.py      tune

The command modules define plain functions; this module registers them on :data:`app`, so no
module imports the app it registers on.
"""

from __future__ import annotations

from typing import Annotated

import typer

from plant.configuration import ConfigError
from plant.fmu_map import FMUError
from study.cli import analyses, batch, bound, model, simulate, tune
from study.cli.common import EXIT_BAD_INPUT
from study.cli.errors import OneLineErrors

# Plain click help (no Rich markup): a flag shows no value placeholder, and a unit in brackets
# such as "[m/s]" is printed as written instead of being read as a Rich style tag.
app = typer.Typer(cls=OneLineErrors, add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="Design and tune model predictive control of a vehicle A/C.")


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version
        typer.echo(f"acstudy {version('acstudy')}")
        raise typer.Exit()


def main_options(version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                                       help="print the version and exit")] = False):
    """Design and tune model predictive control of a vehicle A/C."""


def main() -> None:
    """The console entry point: :data:`app`, with a configuration or FMU failure that a command
    does not catch itself (e.g. deep inside ``sweep`` or ``table2``) reported in one line, exit 2."""
    try:
        app()
    except (ConfigError, FMUError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise SystemExit(EXIT_BAD_INPUT) from None



app.callback()(main_options)
for name, command in (("simulate", simulate.simulate), ("config", simulate.show_config),
                      ("sample", batch.sample), ("run", batch.run), ("report", batch.report),
                      ("study", batch.study), ("tune", tune.tune), ("bench", analyses.bench), ("table2", analyses.table2),
                      ("table1", analyses.table1), ("sweep", analyses.sweep), ("ranges", analyses.ranges),
                      ("plant-map", analyses.plant_map_command), ("oracle", model.oracle), ("bound", bound.bound),
                      ("mismatch", model.mismatch), ("identify", model.identify)):
    app.command(name)(command)
