"""The `pm3rrr` command. Each sub-command parses, calls the library, prints."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import sys
import threading
from importlib import metadata

import typer

from . import analyze as analyze_cmd
from . import codegen as codegen_cmd
from . import compare as compare_cmd
from . import compile as compile_cmd
from . import fidelity as fidelity_cmd
from . import fmu, model, plot, report, run
from . import sweep as sweep_cmd
from . import tune as tune_cmd
from .common import DEBUG, GuardedGroup

#: -h beside --help on every command (sub-commands inherit the root's context settings)
CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"]}

app = typer.Typer(
    help="Study pipeline for integral-manifold control of a flexible-link 3RRR parallel manipulator.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    cls=GuardedGroup,
    context_settings=CONTEXT_SETTINGS,
    rich_markup_mode="markdown",  # docstring paragraphs reflow to the terminal width
)
app.add_typer(model.app, name="model")
app.add_typer(fmu.app, name="fmu")
app.command("run")(run.run)
app.command("compare")(compare_cmd.compare)
app.command("plot")(plot.plot)
app.command("report")(report.report)
app.command("compile")(compile_cmd.compile_)
app.command("sweep")(sweep_cmd.sweep)
app.command("fidelity")(fidelity_cmd.fidelity)
app.command("analyze")(analyze_cmd.analyze)
app.command("tune")(tune_cmd.tune)
app.command("codegen")(codegen_cmd.codegen)


def package_version() -> str:
    """The installed version of pm3rrr."""
    try:
        return metadata.version("pm3rrr")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"pm3rrr {package_version()}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print the version of pm3rrr and exit."
    ),
    debug: bool = typer.Option(False, "--debug", help="Show the Python traceback of an error as well."),
) -> None:
    """Study pipeline for integral-manifold control of a flexible-link 3RRR parallel manipulator."""
    DEBUG["on"] = debug


@app.command("schema")
def schema() -> None:
    """Print the JSON Schema of study files (point your editor's YAML plugin at it)."""
    from pm3rrr.study.definitions.schema import study_json_schema

    typer.echo(json.dumps(study_json_schema(), indent=2))


def entry() -> None:
    """The `pm3rrr` console script: :data:`app`, then an exit that skips the interpreter's teardown.

    The teardown frees the run's objects one by one (CasADi's functions, pandas, scipy: 0.3-0.6 s)
    after every file has been written and closed.  Where a thread or a child process is still
    running, the usual exit waits for it instead."""
    status: str | int | None
    try:
        app()
        status = 0
    except SystemExit as done:
        status = done.code
    if threading.active_count() > 1 or multiprocessing.active_children():
        sys.exit(status)
    if isinstance(status, int):
        code = status
    else:  # None is success; a message is printed and is a failure
        if status is not None:
            print(status, file=sys.stderr)
        code = 0 if status is None else 1
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
