"""The report: well-formed, self-contained HTML; tables that equal the results files."""

from __future__ import annotations

import base64
import html
import io
import json
import os
from html.parser import HTMLParser

import pandas as pd
import pytest
from synthetic_results import VARIANTS, reported_results, write_synthetic_results
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.metrics import METRIC_TEXT
from pm3rrr.study.output.outdir import ResultsError
from pm3rrr.study.report import figures as figures_module
from pm3rrr.study.report.figures import FIGURES
from pm3rrr.study.report.report import print_report_tables, write_report

VOID = {"meta", "img", "br", "hr", "link", "input", "col", "source", "area", "base", "wbr"}
URL_ATTRIBUTES = {"src", "href", "srcset", "action", "poster", "data", "background", "xlink:href", "formaction"}
FACTOR = {"m": 1e3, "rad": 1.0}  # tables show mm and rad


class ReportParser(HTMLParser):
    """Checks that tags balance; collects url attributes and every table by its section id."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.urls: list[tuple[str, str, str]] = []
        self.doctype = None
        self.tables: dict[str, list[list[str]]] = {}
        self.section = None
        self.cell = None
        self.tags: list[str] = []

    def handle_decl(self, decl):
        self.doctype = decl

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        for name, value in attrs:
            if name in URL_ATTRIBUTES:
                self.urls.append((tag, name, value or ""))
            if tag == "section" and name == "id":
                self.section = value
        if tag in VOID:
            return
        self.stack.append(tag)
        if tag == "tr":
            self.tables.setdefault(self.section, []).append([])
        if tag in ("td", "th"):
            self.cell = []

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
            return
        self.stack.pop()
        if tag in ("td", "th"):
            self.tables[self.section][-1].append("".join(self.cell))
            self.cell = None
        if tag == "section":
            self.section = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
    return reported_results(tmp_path_factory)


@pytest.fixture(scope="module")
def page(results_dir):
    text = (results_dir / "report.html").read_text(encoding="utf-8")
    parser = ReportParser()
    parser.feed(text)
    parser.close()
    return text, parser


@pytest.fixture(scope="module")
def metrics(results_dir):
    return pd.read_parquet(results_dir / "metrics.parquet")


def markdown_tables(text: str) -> dict[str, list[list[str]]]:
    """'### title' -> rows of cells (header first, the --- rule dropped)."""
    out: dict[str, list[list[str]]] = {}
    title = None
    for line in text.splitlines():
        if line.startswith("### "):
            title = line[4:]
            out[title] = []
        elif line.startswith("|") and title is not None and not line.startswith("|---"):
            cells = [c.strip().replace("\\|", "|") for c in line.strip("|").split(" | ")]
            out[title].append(cells)
    return out


def cell_value(text: str) -> float:
    return float("nan") if text == "–" else float(text)


def assert_metrics_tables_equal_parquet(tables_by_title, metrics):
    """Every value of metrics.parquet is in the table of its signal, in mm / rad, and nothing else is."""
    for signal, title in (
        ("elastic", "Metrics: elastic displacement v = p − η"),
        ("tracking", "Metrics: tracking error e = p − X_d"),
    ):
        header, *rows = tables_by_title[title]
        assert header[:4] == ["metric", "direction", "unit", "window"]
        variants = [h.split(" ")[0] for h in header[4:]]
        assert variants == list(VARIANTS)
        expected = metrics[metrics["signal"] == signal]
        assert len(rows) * len(variants) == len(expected)
        for row in rows:
            metric = {t.name: k for k, t in METRIC_TEXT.items()}[row[0]]
            for variant, text in zip(variants, row[4:], strict=True):
                sel = expected[
                    (expected.variant == variant) & (expected.metric == metric) & (expected.direction == row[1])
                ]
                assert len(sel) == 1
                unit = sel["unit"].iloc[0]
                assert row[2] == {"m": "mm", "rad": "rad"}[unit]
                assert row[3] == sel["window"].iloc[0]
                assert cell_value(text) == pytest.approx(sel["value"].iloc[0] * FACTOR[unit], rel=1e-3)


# --- HTML ----------------------------------------------------------------------------------------------------


def test_html_is_well_formed(page):
    text, parser = page
    assert parser.doctype.lower() == "doctype html"
    assert parser.errors == [] and parser.stack == []
    assert parser.tags[:3] == ["html", "head", "meta"] and "body" in parser.tags
    assert parser.tags.count("html") == parser.tags.count("body") == 1


def test_html_is_self_contained(page):
    text, parser = page
    assert "http:" not in text and "https:" not in text
    assert "url(" not in text and "@import" not in text
    assert parser.urls, "the figures must be there as images"
    for tag, name, value in parser.urls:
        assert value.startswith("data:") or value.startswith("#"), (tag, name, value[:40])
        assert not value.startswith("//")
    assert "<script" not in text and "<link" not in text


def test_every_figure_is_embedded_as_a_png(page, results_dir):
    _, parser = page
    images = [value for tag, name, value in parser.urls if tag == "img" and name == "src"]
    assert len(images) == len(FIGURES)
    on_disk = sorted((results_dir / "figures" / f"{n}.png").read_bytes() for n in FIGURES)
    decoded = sorted(base64.b64decode(v.removeprefix("data:image/png;base64,"), validate=True) for v in images)
    assert decoded == on_disk


def test_html_metrics_tables_equal_metrics_parquet(page, metrics):
    _, parser = page
    titles = {
        "metrics_elastic": "Metrics: elastic displacement v = p − η",
        "metrics_tracking": "Metrics: tracking error e = p − X_d",
    }
    assert_metrics_tables_equal_parquet({titles[k]: parser.tables[k] for k in titles}, metrics)


def test_html_reductions_equal_comparisons_parquet(page, results_dir):
    _, parser = page
    comparisons = pd.read_parquet(results_dir / "comparisons.parquet")
    header, *rows = parser.tables["reductions"]
    assert all(h.endswith(" [%]") for h in header[3:])  # the unit in every header
    pairs = [tuple(h.removesuffix(" [%]").replace(" †", "").split(" vs ")) for h in header[3:]]
    assert pairs == [("im", "bs"), ("im", "sp"), ("sp", "bs"), ("im_nc", "bs")]
    assert "im_nc † vs bs [%]" in header
    seen = 0
    for row in rows:
        metric = {t.name: k for k, t in METRIC_TEXT.items()}[row[1]]
        for (better, baseline), text in zip(pairs, row[3:], strict=True):
            sel = comparisons[
                (comparisons.better == better)
                & (comparisons.baseline == baseline)
                & (comparisons.signal == row[0])
                & (comparisons.metric == metric)
                & (comparisons.direction == row[2])
            ]
            assert cell_value(text) == pytest.approx(sel["reduction_pct"].iloc[0], rel=1e-3)
            seen += 1
    assert seen == len(comparisons)


def test_html_paper_table_keeps_the_agrees_column(page, results_dir):
    _, parser = page
    paper = pd.read_parquet(results_dir / "paper_comparison.parquet")
    header, *rows = parser.tables["paper"]
    assert header == ["quantity", "paper", "ours", "agrees?", "reason", "note"]
    assert [r[0] for r in rows] == list(paper["quantity"])
    assert [r[3] for r in rows] == ["yes" if a else "no" for a in paper["agrees"]]
    assert all((r[4] == "") == (r[3] == "yes") or r[4] == "" for r in rows)  # reasons only on disagreeing rows
    assert cell_value(rows[0][1]) == pytest.approx(paper["paper"].iloc[0], rel=1e-3)


def test_html_marks_im_nc_as_our_addition(page, results_dir):
    text, parser = page
    manifest = json.loads((results_dir / "manifest.json").read_text())
    header, *rows = parser.tables["variants"]
    marks = {r[0]: r[2] for r in rows}
    assert marks == {v: "yes" if manifest["variants"][v]["reproduction"] else "no: our addition" for v in VARIANTS}
    assert marks["im_nc"] == "no: our addition"
    assert parser.tables["metrics_elastic"][0][-1] == "im_nc †"
    assert "† marks our additions (im_nc: integral manifold" in html.unescape(text)


def test_html_has_plant_solver_and_reproducibility(page, results_dir):
    text, parser = page
    manifest = json.loads((results_dir / "manifest.json").read_text())
    freqs = parser.tables["frequencies"]
    assert [cell_value(c) for c in freqs[1][1:]] == pytest.approx(
        manifest["model_info"]["frequencies_motors_locked_hz"], rel=1e-3
    )
    derived = dict(parser.tables["derived"][1:])
    assert cell_value(derived["epsilon"]) == pytest.approx(manifest["model_info"]["derived"]["epsilon"], rel=1e-3)
    assert cell_value(derived["home pose x [mm]"]) == pytest.approx(187.5)
    header, *rows = parser.tables["solver"]
    wall = header.index("wall time [s]")
    assert [cell_value(r[wall]) for r in rows] == pytest.approx(
        [manifest["variants"][v]["solver"]["wall_time_s"] for v in VARIANTS], rel=1e-3
    )
    repro = dict(parser.tables["reproducibility"][1:])
    assert repro["study hash (sha256)"] == manifest["study_hash"]
    assert {k.removeprefix("package "): v for k, v in repro.items() if k.startswith("package ")} == manifest[
        "package_versions"
    ]
    assert "  duration_s: 0.06" in html.unescape(text)  # the study definition, as YAML


# --- markdown and stdout -------------------------------------------------------------------------------------


def test_markdown_tables_equal_metrics_parquet(results_dir, metrics):
    text = (results_dir / "report.md").read_text(encoding="utf-8")
    assert_metrics_tables_equal_parquet(markdown_tables(text), metrics)
    for name in FIGURES:  # figures by relative path: nothing outside the results folder
        assert f"(figures/{name}.png)" in text
    assert "http" not in text


def test_printed_tables_equal_metrics_parquet(results_dir, metrics):
    out = io.StringIO()
    print_report_tables(results_dir, stream=out)
    tables = markdown_tables(out.getvalue())
    assert_metrics_tables_equal_parquet(tables, metrics)
    assert any(t.startswith("The paper against ours") for t in tables)


def test_cli_report_print_tables(tmp_path, monkeypatch):
    monkeypatch.setattr(figures_module, "FIGURES", {"platform_path": figures_module.fig_platform_path})  # fast
    directory = write_synthetic_results(tmp_path / "cli", n_samples=41)
    result = CliRunner().invoke(app, ["report", str(directory), "--print-tables"])
    assert result.exit_code == 0, result.output
    assert "### Metrics: elastic displacement v = p − η" in result.stdout
    assert "wrote" not in result.stdout  # the file notes go to stderr, stdout is the tables
    assert (directory / "report.html").is_file() and (directory / "report.md").is_file()


# --- failures and atomic writes ------------------------------------------------------------------------------


def test_cli_report_exits_2_naming_the_missing_file(tmp_path):
    directory = write_synthetic_results(tmp_path / "m", n_samples=21)
    (directory / "paper_comparison.parquet").unlink()
    result = CliRunner().invoke(app, ["report", str(directory)])
    assert result.exit_code == 2
    message = "".join(result.output.split())  # rich wraps long lines anywhere
    assert "paper_comparison.parquet:missing;run`pm3rrrrunSTUDY.yaml`" in message
    assert not (directory / "report.html").exists()


def test_write_report_on_a_missing_directory_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="no such results directory"):
        write_report(tmp_path / "nothing")
    with pytest.raises(ResultsError):
        print_report_tables(tmp_path / "nothing")


def test_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "report.html"
    target.write_text("old")

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(target, b"new")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.html"]  # no temporary file left


def test_report_of_a_failed_variant_shows_its_error(tmp_path, monkeypatch):
    monkeypatch.setattr(figures_module, "FIGURES", {"platform_path": figures_module.fig_platform_path})
    directory = write_synthetic_results(tmp_path / "f", n_samples=41, failed=("im_nc",))
    write_report(directory)
    parser = ReportParser()
    parser.feed((directory / "report.html").read_text(encoding="utf-8"))
    rows = {r[0]: r for r in parser.tables["variants"][1:]}
    assert rows["im_nc"][3] == "failed" and "step size below 1e-14 s (at t = 0.031 s)" in rows["im_nc"][4]
    assert [r[-1] for r in parser.tables["metrics_elastic"][1:]] == ["–"] * 14  # no metrics for it


# --- the reading order: summary first, nothing twice ----------------------------------------------------------


def _headings(text: str) -> list[str]:
    return [h for h in (html.unescape(m.split(">", 1)[1]) for m in text.split("<h")[1:] if m[:1] in "123")]


def test_summary_first_with_the_claims_count_from_paper_comparison(page, results_dir):
    text, _ = page
    paper = pd.read_parquet(results_dir / "paper_comparison.parquet")
    body = html.unescape(text)
    summary = body[body.index('id="summary"') : body.index('id="the-paper-against-ours"')]
    assert f"{int(paper['agrees'].sum())} of {len(paper)} of the paper's claims agree" in summary
    assert "with our variant im_nc † in place of im" in summary
    assert '<figure id="figure-key_findings"' in summary  # the key figure is in the summary
    order = [
        body.index(f'id="{k}"')
        for k in (
            "summary",
            "the-paper-against-ours",
            "figures",
            "metrics",
            "methods",
            "appendix-the-study-file",
            "versions-and-study-hash",
        )
    ]
    assert order == sorted(order)


def test_nothing_is_said_twice(page, results_dir):
    text, parser = page
    titles = [t.split("</h")[0] for t in _headings(text)]
    assert len(titles) == len(set(titles)), [t for t in titles if titles.count(t) > 1]
    body = html.unescape(text)
    assert body.count("† marks our additions") == 1
    description = json.loads((results_dir / "manifest.json").read_text())["study_definition"]["description"]
    prose = body.split("</style>")[1].split("<pre>")[0]  # the study file itself is quoted once, in the appendix
    assert prose.count(description) == 1
    assert "*" not in prose  # no markdown leftovers
    images = [value for tag, name, value in parser.urls if tag == "img"]
    assert len(images) == len(set(images))  # no figure twice


def test_figure_captions_say_what_to_look_at(page):
    text, _ = page
    body = html.unescape(text)
    steps = body[body.index('id="figure-steps_at_t_d"') :]
    steps = steps[: steps.index("</figure>")]
    assert "C⁴ only at its ends" in steps and "X_d⁽⁵⁾" in steps and "τf steps by" in steps
    observer = body[body.index('id="figure-observer"') :]
    assert "bs has no observer and is not drawn" in observer[: observer.index("</figure>")]


def test_html_is_printable(page):
    text, _ = page
    assert "@media print" in text and "break-inside: avoid" in text
