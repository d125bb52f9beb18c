"""The `pm3rrr` command. Each sub-command parses, calls the library, prints."""
from __future__ import annotations

import json

import typer

from pm3rrr.study.spec import study_json_schema

from . import compile as compile_cmd
from . import fmu, model, run
from . import plot, report
from .common import DEBUG, GuardedGroup

app = typer.Typer(
    help="Study pipeline for integral-manifold control of a flexible-link 3RRR parallel manipulator.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    cls=GuardedGroup,
)


@app.callback()
def main(debug: bool = typer.Option(False, "--debug", help="show the Python traceback of an error as well")) -> None:
    """Study pipeline for integral-manifold control of a flexible-link 3RRR parallel manipulator."""
    DEBUG["on"] = debug


app.add_typer(model.app, name="model")
app.add_typer(fmu.app, name="fmu")
app.command("run")(run.run)
app.command("compare")(run.compare)
app.command("plot")(plot.plot)
app.command("report")(report.report)
app.command("compile")(compile_cmd.compile_)


@app.command("schema")
def schema() -> None:
    """Print the JSON Schema of study files (point your editor's YAML plugin at it)."""
    typer.echo(json.dumps(study_json_schema(), indent=2))
