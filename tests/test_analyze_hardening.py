"""`pm3rrr analyze`'s summary and inputs (issue 32): a loop unstable at every point of the locus was
summed up as "stable over the locus"; a repeated --at and a --margins file that is no parquet were
internal errors; the peak of a response at the grid's lowest frequency read like a resonance."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.report.analysis import interior_peak, locus_summary, response_peak

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def _analyze(tmp_path: Path, study: Path, *args: str):
    out = tmp_path / "an"
    result = runner.invoke(app, ["analyze", str(study), "--variant", "bs", "--points", "5", "--out", str(out), *args])
    return result, out


def test_a_loop_unstable_at_every_point_is_not_called_stable(tmp_path):
    data = yaml.safe_load((ROOT / "configs" / "paper.yaml").read_text())
    bs = next(c for c in data["controllers"] if c["name"] == "bs")
    bs["gains"] = {"c1": 1e9, "c2": 1e9}
    study = tmp_path / "stiff_gains.yaml"
    study.write_text(yaml.safe_dump(data))
    result, out = _analyze(tmp_path, study)
    assert result.exit_code == 0, result.output
    locus = json.loads((out / "analysis.json").read_text())["variants"]["bs"]["stiffness_locus"]
    assert min(locus["max_real_1_s"]) > 0  # the premise: unstable at every value
    text = " ".join(result.output.split())
    assert "bs: " in text and "unstable over the whole locus" in text and "stable over the locus" not in text


def test_a_time_given_twice_is_analysed_once(tmp_path):
    result, out = _analyze(tmp_path, ROOT / "configs" / "paper.yaml", "--at", "0.03", "--at", "0.01", "--at", "0.03")
    assert result.exit_code == 0, result.output  # before: internal error (t_eval must increase strictly)
    along = json.loads((out / "analysis.json").read_text())["variants"]["bs"]["along_trajectory"]
    assert [a["t_s"] for a in along] == [0.01, 0.03]


def test_margins_that_are_no_parquet_exit_2(tmp_path):
    folder = tmp_path / "margins"
    folder.mkdir()
    (folder / "margins.parquet").write_text("not parquet\n")
    result = runner.invoke(app, ["analyze", str(ROOT / "configs" / "paper.yaml"), "--margins", str(folder)])
    text = " ".join(result.output.split())
    assert result.exit_code == 2 and "not a parquet file" in text and "Fix: give --margins" in text, result.output
    assert "internal error" not in text


def test_the_peak_of_a_response_says_where_it_is():
    f = [0.1, 1.0, 10.0, 40.0, 100.0]
    assert response_peak(f, [5.0, 4.0, 1.0, 3.0, 0.5]) == (5.0, 0.1, "the grid's lowest frequency")
    assert interior_peak(f, [5.0, 4.0, 1.0, 3.0, 0.5]) == (3.0, 40.0)
    assert response_peak(f, [1.0, 2.0, 9.0, 3.0, 0.5]) == (9.0, 10.0, "peak")
    assert response_peak(f, [1.0, 2.0, 3.0, 4.0, 5.0])[2] == "the grid's highest frequency"
    assert interior_peak(f, [5.0, 4.0, 3.0, 2.0, 1.0]) is None
    base = {"values": [1.0, 0.5, 0.1], "crossing": None, "crossing_epsilon": None}
    assert locus_summary({**base, "max_real_1_s": [1.1, 1.2, 1.3]}).startswith("unstable over the whole locus")
    assert locus_summary({**base, "max_real_1_s": [-1.0, -0.5, -0.1]}).startswith("stable over the locus")
    assert "stable at some scales below" in locus_summary({**base, "max_real_1_s": [0.5, -0.5, -0.1]})


def test_analysis_md_names_the_grid_edge(tmp_path):
    result, out = _analyze(tmp_path, ROOT / "configs" / "paper.yaml")
    assert result.exit_code == 0, result.output
    text = (out / "analysis.md").read_text()
    data = json.loads((out / "analysis.json").read_text())["variants"]["bs"]["frequency_response"]
    gain, at_hz, where = response_peak(data["frequencies_hz"], data["tracking_m_per_nm"])
    if where != "peak":
        assert f"({where}, no resonance there)" in text
    assert "at 0.1 Hz |" not in text.replace(" ", " ")
