"""The project carries its own documentation: every link resolves inside the project, nothing points outside."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_every_relative_link_resolves_inside_the_project():
    broken = []
    for page in PAGES:
        for target in LINK.findall(page.read_text(encoding="utf-8")):
            if "://" in target:
                continue
            resolved = (page.parent / target).resolve()
            if not resolved.exists() or ROOT not in resolved.parents:
                broken.append(f"{page.relative_to(ROOT)} -> {target}")
    assert broken == []


def test_nothing_points_outside_the_project():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        assert "../shared" not in text and "SPEC.md" not in text, page


def test_docs_cover_what_a_reader_needs():
    text = {p.name: p.read_text(encoding="utf-8") for p in PAGES[1:]}
    assert "(docs/README.md)" in PAGES[0].read_text(encoding="utf-8")
    assert "ψ(s) = s² (3 l1 − s) / (6 l1)" in text["model.md"] and "q = (p, m)" in text["model.md"]
    for equation in ("eq. 20", "eq. 9", "eq. 29", "eq. 39", "eq. 49", "eq. 71"):
        assert equation in text["controllers.md"], equation
    for column in ("sample", "t_ns", "max_abs_run", "reason"):
        assert f"`{column}`" in text["results.md"], column


def test_every_code_path_the_docs_name_exists():
    """A module or folder a page names in backticks (`study/control/controller.py`, `fmu/c`) is there."""
    path = re.compile(r"`((?:study|fmu|cli|tests|benchmarks|configs)/[A-Za-z0-9_./]*)`")
    missing = [
        f"{page.relative_to(ROOT)}: {name}"
        for page in PAGES
        for name in path.findall(page.read_text("utf-8"))
        if not (ROOT / name.rstrip("/")).exists() and "*" not in name
    ]
    assert missing == []


def test_results_md_names_every_time_series_column():
    """Every column the engine writes, on a board too (the board's 15 were only in board.md; issue 32);
    tests/test_board.py checks the same against a board run's parquet."""
    from helpers import undocumented_columns

    from pm3rrr.study.run import columns as C

    assert undocumented_columns(C.timeseries_columns(board=True)) == []
    assert undocumented_columns(["tau_law4_nm", "nonsense_m"]) == ["tau_law4_nm", "nonsense_m"]  # the check bites
