"""The command line as a user meets it: -h and --version, help texts, `pm3rrr compare` in a pipe at 80 columns."""

from __future__ import annotations

import io
import json
import re

import pandas as pd
import pytest
import typer
import yaml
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


def test_the_solver_table_in_a_pipe_wraps_and_cuts_no_header_nor_number():
    """Issue 32: `pm3rrr run ... > log` cut the headers (vari..., stat..., bui...) and a build time (19.…)."""
    from types import SimpleNamespace

    from rich.console import Console

    from pm3rrr.cli.run import solver_table
    from pm3rrr.study.systems.solver import SolverStats

    stats = SolverStats("radau5", 12345, 123456, 1234, 12345, 19.123456, True, "ok")
    runs = [
        SimpleNamespace(
            name=n, status="ok", stats=stats, build_time_s=19.87654, compiled=True, evaluation="radau5/compiled"
        )
        for n in ("bs", "sp", "im", "im_nc_with_a_long_name")
    ]
    out = io.StringIO()
    Console(file=out, width=80, force_terminal=False).print(solver_table(runs))  # a pipe: 80 columns
    text = out.getvalue()
    assert "…" not in text and max(len(line) for line in text.splitlines()) <= 80
    words = text.split()
    for word in ("variant", "status", "steps", "nfev", "njev", "nlu", "19.12", "19.88", "12345", "123456"):
        assert word in words, (word, text)
    rows = [line.split()[0] for line in text.splitlines() if line.split() and line.split()[0] in ("bs", "sp", "im")]
    assert rows == ["bs", "sp", "im"]


def test_the_runs_are_written_and_listed_in_the_study_s_order_whatever_order_they_finish_in(tmp_path, monkeypatch):
    """Issue 32: the solver table listed sp, bs, im, im_nc (as they finished) under progress lines bs, sp, im, im_nc."""
    from types import SimpleNamespace

    from pm3rrr.study.output import execution

    study = SimpleNamespace(controllers=[SimpleNamespace(name=n) for n in ("bs", "sp", "im", "im_nc")])

    def finish_backwards(study, wanted, progress, on_time=None, on_done=None, workers=1):
        assert wanted == ["bs", "sp", "im", "im_nc"]  # asked as im, bs, im_nc, sp: run in the study's order
        for name in reversed(wanted):
            on_done(SimpleNamespace(name=name, status="failed"))

    monkeypatch.setattr(execution, "run_study", finish_backwards)
    outcome = execution.run_and_write(study, ["im", "bs", "im_nc", "sp"], tmp_path / "out")
    assert [r.name for r in outcome.runs] == ["bs", "sp", "im", "im_nc"] and outcome.written is None


def test_run_compiles_on_first_use_and_says_what_happened(tmp_path, monkeypatch):
    """A study's loops are compiled by its first run (and the run says so); without gcc it runs interpreted
    and says why."""
    from pm3rrr.study.definitions.study import load_study
    from pm3rrr.study.run import batch

    data = yaml.safe_load(open("configs/paper.yaml"))
    data["trajectory"].update(displacement=[0.005, 0.0, 0.0], duration_s=0.005)
    data["simulation"].update(t_stop_s=0.006)
    data["controllers"] = [c for c in data["controllers"] if c["name"] == "bs"]
    data["comparisons"] = []
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    result = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "a"), "--no-report"], terminal_width=100)
    assert result.exit_code == 0, result.output
    said = " ".join(result.output.split())
    assert "compiled loop_bs (their first use" in said or "compiled loops from the function cache: loop_bs" in said
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert manifest["variants"]["bs"]["evaluation"] == "radau5/compiled"
    again = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "b"), "--no-report"], terminal_width=100)
    assert "compiled loops from the function cache: loop_bs" in " ".join(again.output.split())
    assert batch.compile_loops(load_study(path), ["bs"]).present == ["loop_bs"]
    monkeypatch.setattr(batch, "compiler_available", lambda: False)
    assert batch.compile_loops(load_study(path), ["bs"]).present == ["loop_bs"]  # compiled: no gcc needed
    data["plant"]["modes_per_link"] = 4  # a loop no test compiles
    path.write_text(yaml.safe_dump(data))
    outcome = batch.compile_loops(load_study(path), ["bs"])
    assert outcome.interpreted.startswith("no C compiler") and "interpreted" in outcome.summary()
