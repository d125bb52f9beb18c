"""`pm3rrr tune`: the tune section's errors (exit 2 naming the field), the objective with its
penalties, and a small tuning on a local cluster that resumes and reports."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.definitions.tunespec import TuneSpec
from pm3rrr.study.sweep.tune import evaluate_trial

runner = CliRunner()


def _study(tune: dict, controllers=None) -> dict:
    return {
        "name": "tune_test",
        "controllers": controllers or [{"name": "bs", "kind": "bs"}, {"name": "im", "kind": "im"}],
        "tune": tune,
    }


BASE_TUNE = {
    "gains": {"bs": {"c1": {"low": 20.0, "high": 100.0, "scale": "log"}}},
    "objectives": [{"tracking_mean_translation_m": 1.0}],
}


def _write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    "change, words",
    [
        ({"gains": {"bs": {"k_f": {"low": 1.0, "high": 2.0}}}}, "tune.gains.bs.k_f: kind bs does not have k_f"),
        ({"gains": {"im": {"k_f": {"low": 90.0, "high": 30.0}}}}, "tune.gains.im.k_f: low = 90 is not below high = 30"),
        ({"gains": {"im": {"eps1": {"low": 0.0, "high": 0.1, "scale": "log"}}}}, "a log scale needs low > 0"),
        ({"gains": {"im": {"c1": {"low": -5.0, "high": 10.0}}}}, "tune.gains.im.c1.low: -5 is not a valid c1"),
        ({"gains": {"nope": {"c1": {"low": 1.0, "high": 2.0}}}}, "tune.gains.nope: 'nope' is not a controller"),
        ({"gains": {"im": {"zeta": {"low": 1.0, "high": 2.0}}}}, "'zeta' is not a gain"),
        (
            {"objectives": [{"tracking_mean_m": 1.0}]},
            "tune.objectives.0.tracking_mean_m: 'tracking_mean_m' is not a metric",
        ),
        (
            {"constraints": {"metrics": {"elastic_max_m": 1e-3}}},
            "tune.constraints.metrics.elastic_max_m: 'elastic_max_m' is not a metric",
        ),
        (
            {
                "sampler": "cmaes",
                "objectives": [{"tracking_mean_translation_m": 1.0}, {"elastic_mean_translation_m": 1.0}],
            },
            "tune.sampler: CMA-ES optimizes one objective",
        ),
        ({"trials": 0}, "tune.trials"),
        (
            {"robust": {"samples": 2, "fields": {"plant.no_such_kg": {"distribution": "uniform", "spread": 0.1}}}},
            "tune.robust",
        ),
    ],
)
def test_bad_tune_sections_exit_2_naming_the_field(tmp_path, change, words):
    path = _write(tmp_path, _study({**BASE_TUNE, **change}))
    result = runner.invoke(app, ["tune", str(path), "--out", str(tmp_path / "out"), "--no-compile"])
    assert result.exit_code == 2, result.output
    assert words in " ".join(result.output.split()), result.output
    assert str(path) in result.output.replace("\n", "")
    assert not (tmp_path / "out").exists()  # nothing written for bad input


def test_a_study_without_tune_section(tmp_path):
    path = _write(tmp_path, {"name": "plain"})
    result = runner.invoke(app, ["tune", str(path), "--no-compile"])
    assert result.exit_code == 2 and "has no tune section" in result.output


def _row(**values) -> dict:
    row = {"status": "ok", "tracking_mean_translation_m": 1e-3, "run_cpu_s": 0.1}
    row.update({f"torque_max_abs_run_motor{i}_nm": 10.0 for i in (1, 2, 3)})
    row.update(values)
    return row


def test_objective_statistic_and_penalty():
    spec = TuneSpec.model_validate(
        {
            "gains": {"bs": {"c1": {"low": 1.0, "high": 2.0}}},
            "objectives": [{"tracking_mean_translation_m": 2.0}],
            "constraints": {"peak_torque_nm": 20.0},
            "penalty": 10.0,
        }
    )
    ok = evaluate_trial(spec, [_row(), _row(tracking_mean_translation_m=3e-3)], reference=[4e-3])
    assert ok.feasible and ok.values == pytest.approx([4e-3]) and ok.raw == ok.values and ok.cpu_s == pytest.approx(0.2)
    over = evaluate_trial(spec, [_row(), _row(torque_max_abs_run_motor2_nm=25.0)], reference=[4e-3])
    assert not over.feasible and over.violation == pytest.approx(0.25)
    assert over.values[0] == pytest.approx(over.raw[0] + 10.0 * 4e-3 * 0.25)
    failed = evaluate_trial(spec, [{"status": "failed"}], reference=[4e-3])
    assert not failed.feasible and failed.failed_runs == 1 and failed.values[0] == pytest.approx(4e-3 * 11)
    robust = TuneSpec.model_validate(
        {
            **spec.model_dump(),
            "robust": {
                "samples": 3,
                "fields": {"plant.platform_mass_kg": {"distribution": "uniform", "spread": 0.1}},
                "statistic": "percentile",
                "percentile": 50.0,
            },
        }
    )
    rows = [_row(tracking_mean_translation_m=v) for v in (1e-3, 5e-3, 2e-3)]
    assert evaluate_trial(robust, rows, None).raw[0] == pytest.approx(2 * 2e-3)  # the median, weighted


@pytest.mark.slow
@pytest.mark.dask
def test_a_small_tuning_runs_resumes_and_reports(tmp_path):
    """bs's c1 over 3 trials on one worker: a row per trial, the best feasible gain in tune.json and the
    report; the same command with trials: 4 resumes (3 trials kept) and adds one."""
    tune = {
        "gains": {"bs": {"c1": {"low": 30.0, "high": 90.0, "scale": "log"}}},
        "objectives": [{"tracking_mean_translation_m": 1.0, "elastic_mean_translation_m": 1.0}],
        "constraints": {"peak_torque_nm": 200.0},
        "trials": 3,
        "seed": 3,
    }
    data = _study(tune, [{"name": "bs", "kind": "bs"}])
    data["simulation"] = {"t_stop_s": 0.08}
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["tune", str(_write(tmp_path, data)), "--out", str(out), "--workers", "1", "--no-compile"]
    )
    assert result.exit_code == 0, result.output
    trials = pd.read_parquet(out / "trials.parquet")
    assert len(trials) == 3 and set(trials["state"]) == {"COMPLETE"} and trials["feasible"].all()
    best = json.loads((out / "tune.json").read_text())["best"]["bs"]
    assert best["objectives"][0] == pytest.approx(trials["raw_objective_1"].min())
    assert 30.0 <= best["gains"]["c1"] <= 90.0
    text = (out / "tune.md").read_text()
    assert "Best gains" in text and "no trial met" not in text and (out / "figures" / "tune_convergence.png").exists()
    (out / "tune.md").unlink()
    reported = runner.invoke(app, ["report", str(out)])  # the tuning's report, not a sweep's
    assert reported.exit_code == 0 and (out / "tune.md").exists() and not (out / "report.md").exists()
    assert runner.invoke(app, ["compare", str(out)]).stdout.startswith("# Tuning: tune_test")
    runs = pd.read_parquet(out / "runs.parquet")
    assert len(runs) == 1 + 3  # the paper's gains and the trials (the best gains reuse a trial's run: its key)
    data["tune"]["trials"] = 4
    result = runner.invoke(
        app, ["tune", str(_write(tmp_path, data)), "--out", str(out), "--workers", "1", "--no-compile"]
    )
    assert result.exit_code == 0, result.output
    assert "bs 4 (resumed 3)" in result.output
    assert len(pd.read_parquet(out / "trials.parquet")) == 4
    data["tune"]["constraints"] = {"peak_torque_nm": 1.0}  # another section: refused, its trials would mix
    result = runner.invoke(
        app, ["tune", str(_write(tmp_path, data)), "--out", str(out), "--workers", "1", "--no-compile"]
    )
    assert result.exit_code == 2 and "holds the trials of another study or tune section" in result.output
    data["tune"]["trials"] = 2  # in a folder of its own, no trial meets it: a clear result, not an error
    result = runner.invoke(
        app, ["tune", str(_write(tmp_path, data)), "--out", str(tmp_path / "none"), "--workers", "1", "--no-compile"]
    )
    assert result.exit_code == 0, result.output
    assert "no trial of bs met the constraints" in " ".join(result.output.split())
    assert json.loads((tmp_path / "none" / "tune.json").read_text())["best"]["bs"] is None
    assert "no trial met the constraints" in (tmp_path / "none" / "tune.md").read_text()


def test_pareto_front_and_convergence_figures():
    """The report's figures on a synthetic two-objective tuning (one infeasible trial left out)."""
    import pandas as pd

    from pm3rrr.study.report.tunereport import fig_convergence, fig_pareto

    trials = pd.DataFrame(
        {
            "variant": ["im"] * 4 + ["bs"] * 2,
            "trial": [0, 1, 2, 3, 0, 1],
            "state": ["COMPLETE"] * 6,
            "feasible": [True, True, False, True, True, True],
            "raw_objective_1": [1.0, 2.0, 0.5, 3.0, 2.0, 1.5],
            "raw_objective_2": [3.0, 1.0, 0.1, 2.5, 1.0, 2.0],
        }
    )
    for png in (fig_convergence(trials), fig_pareto(trials)):
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


@pytest.mark.slow
@pytest.mark.dask
def test_an_interrupted_tuning_keeps_its_trials_and_resumes(tmp_path):
    """Ctrl-C after the first round: the outcome says interrupted and tune.db keeps the told trials
    (trials.parquet waits for the end); the same call again completes from there."""
    from pm3rrr.study.sweep.trials import completed
    from pm3rrr.study.sweep.tune import load_tune, open_studies, run_tune

    tune = {
        "gains": {"bs": {"c1": {"low": 30.0, "high": 90.0}}},
        "objectives": [{"tracking_mean_translation_m": 1.0}],
        "trials": 3,
    }
    data = _study(tune, [{"name": "bs", "kind": "bs"}])
    data["simulation"] = {"t_stop_s": 0.08}
    plan = load_tune(_write(tmp_path, data))
    calls = []

    def interrupt(done: int, total: int) -> None:
        calls.append(done)
        if len(calls) == 2:  # after the paper gains (call 1) and the first round of trials
            raise KeyboardInterrupt

    out = tmp_path / "out"
    outcome = run_tune(plan, out, workers=1, on_progress=interrupt, compile_loops=False)
    assert outcome.interrupted and calls == [0, 1] and not (out / "trials.parquet").exists()
    assert len(completed(open_studies(plan, out)["bs"])) == 1
    rest = run_tune(plan, out, workers=1, compile_loops=False)
    assert not rest.interrupted and rest.resumed == {"bs": 1} and rest.trials == {"bs": 3}
    assert len(pd.read_parquet(out / "trials.parquet")) == 3
