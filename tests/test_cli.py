"""The command line as a user meets it: -h and --version, help texts, `pm3rrr compare` in a pipe at 80 columns."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import pandas as pd
import pytest
import typer
from synthetic_results import write_synthetic_results
from typer.testing import CliRunner

from pm3rrr.cli.main import app, package_version
from pm3rrr.study.output.read import load_results
from pm3rrr.study.report.tables import compare_tables

runner = CliRunner()


def all_commands() -> list[tuple[list[str], object]]:
    """Every command and group of `pm3rrr` with the words that reach it."""
    out = []

    def walk(command, path: list[str]) -> None:
        out.append((path, command))
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, path + [name])

    walk(typer.main.get_command(app), [])
    return out


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    return write_synthetic_results(tmp_path_factory.mktemp("cli") / "synthetic", n_samples=41)


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout.strip() == f"pm3rrr {package_version()}"
    assert re.fullmatch(r"\d+\.\d+\.\d+.*", package_version())


@pytest.mark.parametrize("path", [p for p, _ in all_commands()], ids=lambda p: " ".join(p) or "pm3rrr")
def test_dash_h_is_help_everywhere(path):
    short = runner.invoke(app, path + ["-h"])
    long = runner.invoke(app, path + ["--help"])
    assert short.exit_code == 0 and short.stdout == long.stdout and "Usage:" in short.stdout


@pytest.mark.parametrize("path", [p for p, _ in all_commands()], ids=lambda p: " ".join(p) or "pm3rrr")
def test_flags_show_no_value_in_help(path):
    """typer showed `--debug <bool>`, `--no-report <bool>`: as if the flag took a value (issue 32)."""
    result = runner.invoke(app, path + ["--help"], env={"COLUMNS": "160"})
    assert result.exit_code == 0 and "<bool>" not in result.stdout, result.stdout
    flags = [p for p in typer.main.get_command(app).params if getattr(p, "is_flag", False)]
    assert not path or flags  # the root has flags (--version, --debug): the check sees them


def test_help_texts_are_sentences():
    """Every command's help and every option's help starts with a capital and ends with a full stop."""
    problems = []
    for path, command in all_commands():
        texts = [("command", command.help or "")] + [
            (param.name, param.help or "")
            for param in command.params
            if param.help and param.name not in ("help", "install_completion", "show_completion")
        ]
        for name, text in texts:
            text = " ".join(text.split())
            if not text or not text[0].isupper() or not text.endswith((".", ".)")):
                problems.append(f"{' '.join(path) or 'pm3rrr'} {name}: {text!r}")
    assert problems == []


def test_help_paragraphs_reflow_at_80_columns():
    """Docstring line breaks must not survive as breaks in the middle of a sentence."""
    result = runner.invoke(app, ["run", "--help"], terminal_width=80)
    lines = [line.strip() for line in result.stdout.splitlines()]
    start = next(k for k, line in enumerate(lines) if line.startswith("Writes"))
    paragraph = lines[start : lines.index("", start)]
    assert all(len(line) > 60 for line in paragraph[:-1]), paragraph  # filled lines, not the docstring's breaks


def _numbers(frame: pd.DataFrame, digits: int) -> list[str]:
    return [f"{v:.{digits}g}" for v in frame.select_dtypes("number").to_numpy().ravel() if pd.notna(v)]


def test_compare_table_keeps_every_number_at_80_columns(results_dir):
    result = runner.invoke(app, ["compare", str(results_dir)], terminal_width=80)  # piped: rich uses 80 columns
    assert result.exit_code == 0, result.output
    assert "…" not in result.stdout
    assert max(len(line) for line in result.stdout.splitlines()) <= 80
    tables = compare_tables(load_results(results_dir))
    cells = set(result.stdout.split())
    missing = [n for n in _numbers(tables["metrics"], 4) + _numbers(tables["reductions"], 3) if n not in cells]
    assert missing == []
    assert all(c.endswith("[%]") for c in tables["reductions"].columns[3:])


def test_compare_csv_and_json_parse_back_equal_to_the_tables(results_dir):
    tables = compare_tables(load_results(results_dir))
    csv = runner.invoke(app, ["compare", str(results_dir), "--format", "csv"])
    assert csv.exit_code == 0 and "wrote" not in csv.stdout  # the file note goes to stderr
    sections = dict(part.split("\n", 1) for part in csv.stdout.strip().split("# ")[1:])
    assert list(sections) == list(tables)
    for name, frame in tables.items():
        expected = frame.reset_index(drop=True).replace("", float("nan"))  # CSV has no empty string apart from NaN
        pd.testing.assert_frame_equal(pd.read_csv(io.StringIO(sections[name])), expected, check_dtype=False, rtol=1e-12)
    out = json.loads(runner.invoke(app, ["compare", str(results_dir), "--format", "json"]).stdout)
    assert out["metrics"] == json.loads(tables["metrics"].to_json(orient="records"))


def test_compare_markdown_and_a_bad_format(results_dir):
    result = runner.invoke(app, ["compare", str(results_dir), "--format", "markdown"])
    assert result.exit_code == 0 and result.stdout.startswith("# synthetic: metrics and comparisons")
    assert (results_dir / "comparison.md").read_text() in result.stdout
    bad = runner.invoke(app, ["compare", str(results_dir), "--format", "xml"])
    assert bad.exit_code == 2 and "table, markdown, csv, json" in " ".join(bad.output.split())


@pytest.mark.slow
def test_the_console_script_exits_with_the_command_s_code_and_all_its_output(tmp_path):
    """`pm3rrr` leaves without the interpreter's teardown: the exit code and every line still arrive."""
    import subprocess
    import sys

    def pm3rrr(*args):
        script = "import sys; from pm3rrr.cli.main import entry; sys.argv[0] = 'pm3rrr'; entry()"
        return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, cwd=tmp_path)

    done = pm3rrr("--version")
    assert done.returncode == 0 and done.stdout == f"pm3rrr {package_version()}\n"
    done = pm3rrr("schema")
    assert done.returncode == 0 and json.loads(done.stdout)["title"]  # a long output, whole in a pipe
    done = pm3rrr("run", "missing.yaml")
    assert done.returncode == 2 and "missing.yaml: no such file" in done.stderr
    done = pm3rrr("no-such-command")
    assert done.returncode == 2 and "No such command" in done.stderr


def test_the_compile_hint_names_what_ran_interpreted_and_only_when_a_compiler_would_help(monkeypatch):
    from types import SimpleNamespace

    from pm3rrr.cli import run as run_cli
    from pm3rrr.study.systems import compiler

    runs = [SimpleNamespace(name="im", compiled=False), SimpleNamespace(name="bs", compiled=True)]
    monkeypatch.setattr(compiler, "compiler_available", lambda: True)
    hint = run_cli._compile_hint(runs, Path("configs/paper.yaml"))
    assert hint.startswith("im ran interpreted") and "`pm3rrr compile configs/paper.yaml`" in hint and "bs" not in hint
    assert run_cli._compile_hint(runs[1:], Path("configs/paper.yaml")) is None  # all compiled
    monkeypatch.setattr(compiler, "compiler_available", lambda: False)
    assert run_cli._compile_hint(runs, Path("configs/paper.yaml")) is None  # compiling is not possible here
