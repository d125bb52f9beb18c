"""Attacks of issue 23 that gave a traceback, an internal error or a wrong message (items 4 and 7):
each is now a message naming the file, the field and the fix, with exit code 2, and writes nothing."""

import copy
import os
from pathlib import Path

import pandas as pd
import pytest
import yaml
from synthetic_results import write_synthetic_results
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.definitions.study import StudyError, load_study
from pm3rrr.study.output.outdir import ResultsError
from pm3rrr.study.sweep.store import RUNS_DIR, read_runs

runner = CliRunner()
SHORT = {
    "name": "errs",
    "trajectory": {"kind": "poly9", "duration_s": 0.06},
    "simulation": {"t_stop_s": 0.06, "output_step_s": 0.001},
    "sweep": {"grid": {"plant.platform_mass_kg": [0.4]}, "variants": ["bs"]},
}


def _plain(output: str) -> str:
    return " ".join(output.split())


@pytest.mark.parametrize("variable", ["PM3RRR_MAX_STUDY_FILE_BYTES", "PM3RRR_MAX_STUDY_VALUES"])
@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1e400"])
def test_an_infinite_limit_in_the_environment_is_a_message(variable, value, monkeypatch):
    monkeypatch.setenv(variable, value)
    with pytest.raises(StudyError, match=f"{variable}='{value}' is not a finite number. Fix: set it to a whole"):
        load_study("configs/paper.yaml")
    result = runner.invoke(app, ["model", "info", "configs/paper.yaml"])
    assert result.exit_code == 2 and "internal error" not in result.output and variable in result.output


def test_a_device_as_the_study_file_is_not_reported_as_missing():
    result = runner.invoke(app, ["run", "/dev/zero", "--no-report"])
    assert result.exit_code == 2
    assert "/dev/zero: not a regular file (a device, a pipe or a socket)" in _plain(result.output)
    assert "no such file" not in result.output


def _foreign_part(folder: Path) -> Path:
    (folder / RUNS_DIR).mkdir(parents=True)
    path = folder / RUNS_DIR / "data.parquet"
    pd.DataFrame({"a": [1, 2], "b": [0.5, 0.25]}).to_parquet(path)
    return path


def test_a_foreign_parquet_in_runs_parquet_is_named_in_sweep_and_compare(tmp_path):
    out = tmp_path / "out"
    part = _foreign_part(out)
    with pytest.raises(ResultsError, match="not a part of a pm3rrr sweep .*run_key, point, variant, status"):
        read_runs(out)
    study_file = tmp_path / "sweep.yaml"
    study_file.write_text(yaml.safe_dump(copy.deepcopy(SHORT), sort_keys=False))
    result = runner.invoke(app, ["sweep", str(study_file), "--out", str(out), "--no-compile", "--workers", "1"])
    assert result.exit_code == 2, result.output
    assert part.name in result.output and RUNS_DIR in result.output
    assert "internal error" not in result.output and "Fix: move it out of" in _plain(result.output)
    assert sorted(os.listdir(out)) == [RUNS_DIR] and os.listdir(out / RUNS_DIR) == ["data.parquet"]
    (out / "manifest.json").write_text(
        '{"kind": "sweep", "study": "errs", "sweep": {}, "fields": [], "variants": ["bs"], "planned": []}'
    )
    result = runner.invoke(app, ["compare", str(out)])
    assert result.exit_code == 2 and "internal error" not in result.output
    assert "not a part of a pm3rrr sweep" in _plain(result.output)


def test_plot_refuses_a_symlinked_figures_folder_and_leaves_its_target_alone(tmp_path):
    results = write_synthetic_results(tmp_path / "r", n_samples=41)
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "fig4_elastic_displacement.png").write_bytes(b"mine")
    (results / "figures").symlink_to(target, target_is_directory=True)
    result = runner.invoke(app, ["plot", str(results)])
    assert result.exit_code == 2, result.output
    assert "is a symbolic link" in _plain(result.output) and "Fix:" in result.output
    assert (target / "fig4_elastic_displacement.png").read_bytes() == b"mine"
    assert os.listdir(target) == ["fig4_elastic_displacement.png"]


def test_a_plant_named_like_the_summary_figures_folder_is_refused(tmp_path):
    data = yaml.safe_load(open("configs/fidelity.yaml"))
    data["plants"][0]["name"] = "fidelity_figures"
    path = tmp_path / "fid.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    result = runner.invoke(app, ["fidelity", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert "plants.0.name: 'fidelity_figures' is the folder of the fidelity summary's figures" in _plain(result.output)
    assert not (tmp_path / "out").exists()


def test_columns_zero_still_prints(tmp_path):
    import subprocess
    import sys

    env = {**os.environ, "COLUMNS": "0"}
    exe = str(Path(sys.executable).with_name("pm3rrr"))
    shown = subprocess.run(
        [exe, "model", "info", "configs/paper.yaml"], capture_output=True, text=True, env=env, timeout=120
    )
    assert shown.returncode == 0, shown.stderr
    assert "k_s" in shown.stdout and len(shown.stdout.splitlines()) > 10


def test_cache_warnings_are_one_line_without_a_source_path(tmp_path, monkeypatch, capsys):
    """A cache that cannot be written used to print a raw `.../cache.py:NN: UserWarning: ...` line."""
    import warnings

    from pm3rrr.cli import common
    from pm3rrr.study.systems.cache import CacheWarning

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        monkeypatch.setattr(warnings, "showwarning", common._show_warning)
        warnings.warn("could not write the function cache X", CacheWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err.strip() == "warning: could not write the function cache X"
