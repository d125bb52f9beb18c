"""Sweeps on a dask LocalCluster of two worker processes: rows equal separate runs, resume,
failures recorded, interruption keeps finished runs (short horizon: a 0.06 s move, no settling)."""

import copy
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.sweep import runner as sweeprun
from pm3rrr.study.sweep.margin import run_margin
from pm3rrr.study.sweep.plan import load_sweep
from pm3rrr.study.sweep.runner import dask_client, run_sweep
from pm3rrr.study.sweep.store import current_table, read_manifest, read_runs
from pm3rrr.study.sweep.task import metric_column, metric_names

pytestmark = [pytest.mark.slow, pytest.mark.dask]

runner = CliRunner()
SHORT = {
    "name": "grid",
    "trajectory": {"kind": "poly9", "duration_s": 0.06},
    "simulation": {"t_stop_s": 0.06, "output_step_s": 0.001},
    "limits": {"max_wall_time_s": 60},
}
GRID = {
    "grid": {"plant.platform_mass_kg": [0.4, 0.6], "controllers[sp].gains.k_f": [50.0, 70.0]},
    "variants": ["bs", "sp"],
}


def _study_file(tmp_path, sweep, name="sweep.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump({**copy.deepcopy(SHORT), "sweep": sweep}, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def scheduler():
    """One LocalCluster of 2 single-threaded processes for the module (workers load each structure once)."""
    with dask_client(workers=2) as (client, info):
        assert info.kind == "local" and info.workers == 2 and info.threads_per_worker == 1
        assert len(client.scheduler_info()["workers"]) == 2
        yield info.address


@pytest.fixture(scope="module")
def grid_sweep(tmp_path_factory, scheduler):
    tmp = tmp_path_factory.mktemp("grid")
    path = _study_file(tmp, GRID)
    plan = load_sweep(path)
    outcome = run_sweep(plan, tmp / "out", scheduler=scheduler)
    return tmp, path, plan, outcome


def test_grid_rows_equal_separate_runs_of_the_same_points(grid_sweep):
    tmp, _, plan, outcome = grid_sweep
    assert (outcome.planned, outcome.ok, outcome.failed, outcome.error, outcome.reused) == (8, 8, 0, 0, 0)
    assert outcome.ran == 6  # bs does not read sp's k_f: its two runs per mass are one task
    table = current_table(outcome.out_dir)
    assert len(table) == 8 and set(table["status"]) == {"ok"}
    assert sorted(zip(table["point"], table["variant"])) == sorted((p, v) for p in range(4) for v in ("bs", "sp"))
    for point in plan.points:
        point_file = tmp / f"point{point.index}.yaml"
        point_file.write_text(yaml.safe_dump(point.study.model_dump(mode="json")))
        result = runner.invoke(
            app,
            [
                "run",
                str(point_file),
                "--out",
                str(tmp / f"run{point.index}"),
                "--no-report",
                "--variant",
                "bs",
                "--variant",
                "sp",
            ],
        )
        assert result.exit_code == 0, result.output
        metrics = pd.read_parquet(tmp / f"run{point.index}" / "metrics.parquet")
        assert len(metrics) == 2 * len(metric_names(board=False))
        for variant in ("bs", "sp"):
            row = table[(table.point == point.index) & (table.variant == variant)].iloc[0]
            assert row["plant.platform_mass_kg"] == point.values["plant.platform_mass_kg"]
            for m in metrics[metrics.variant == variant].itertuples():
                stored = row[metric_column(m.signal, m.metric, m.direction, m.unit)]
                # the workers' BLAS is single-threaded, this process's is not: LU round-off differs and
                # grows through the adaptive steps to ~1e-8 (exact equality: the next test)
                assert stored == pytest.approx(m.value, rel=1e-6, abs=1e-12), (point.index, variant, m)
    # the points differ: a heavier platform moves the elastic vibration
    bs = table[table.variant == "bs"].sort_values("point")
    assert bs["elastic_max_abs_x_m"].nunique() == 2


def test_a_row_equals_a_separate_run_exactly_with_the_workers_blas_threads(grid_sweep):
    tmp, _, plan, outcome = grid_sweep
    point = plan.points[3]
    point_file = tmp / "exact.yaml"
    point_file.write_text(yaml.safe_dump(point.study.model_dump(mode="json")))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    subprocess.run(
        [
            sys.executable,
            "-c",
            "from pm3rrr.cli.main import app; app()",
            "run",
            str(point_file),
            "--out",
            str(tmp / "exact"),
            "--no-report",
            "--variant",
            "sp",
        ],
        env=env,
        check=True,
        capture_output=True,
    )
    metrics = pd.read_parquet(tmp / "exact" / "metrics.parquet")
    row = current_table(outcome.out_dir).query("point == 3 and variant == 'sp'").iloc[0]
    for m in metrics.itertuples():
        assert row[metric_column(m.signal, m.metric, m.direction, m.unit)] == m.value, m


def test_manifest_records_the_sweep_the_versions_and_the_cluster(grid_sweep):
    _, _, plan, outcome = grid_sweep
    manifest = read_manifest(outcome.out_dir)
    assert manifest["sweep"]["grid"] == {
        "plant.platform_mass_kg": [0.4, 0.6],
        "controllers[sp].gains.k_f": [50.0, 70.0],
    }
    assert manifest["cluster"]["workers"] == 2 and manifest["cluster"]["kind"] == "scheduler"
    assert "dask" in manifest["package_versions"] and "distributed" in manifest["package_versions"]
    assert len(manifest["planned"]) == 8 and not manifest["interrupted"]
    parts = list((outcome.out_dir / "runs.parquet").glob("*.parquet"))
    assert parts and not list((outcome.out_dir / "runs.parquet").glob(".*"))  # no temporary left
    dataset = pd.read_parquet(outcome.out_dir / "runs.parquet")  # the folder reads as one dataset
    assert len(dataset) == 8 and str(dataset["solver_steps"].dtype) == "Int64" and dataset["reason"].isna().all()


def test_resume_skips_finished_runs_and_a_changed_sweep_reuses_its_old_runs(grid_sweep, scheduler):
    tmp, path, plan, first = grid_sweep
    again = run_sweep(load_sweep(path), first.out_dir, scheduler="tcp://127.0.0.1:1")  # never contacted
    assert (again.reused, again.ran, again.cluster) == (8, 0, None)
    wider = copy.deepcopy(GRID)
    wider["grid"]["plant.platform_mass_kg"] = [0.4, 0.6, 0.8]
    more = run_sweep(load_sweep(_study_file(tmp, wider, "wider.yaml")), first.out_dir, scheduler=scheduler)
    assert (more.planned, more.reused, more.ran, more.ok) == (12, 8, 3, 4)
    table = current_table(first.out_dir)
    assert len(table) == 12 and table["plant.platform_mass_kg"].max() == 0.8
    assert len(read_runs(first.out_dir)) == 12  # nothing stored twice
    result = runner.invoke(app, ["sweep", str(path), "--out", str(first.out_dir)])
    assert result.exit_code == 0, result.output
    assert "8 reused" in result.output


def test_a_failing_point_is_recorded_and_the_others_finish(tmp_path, scheduler):
    sweep = {
        "grid": {"limits.max_solver_steps": [20, 100_000], "plant.platform_mass_kg": [0.5, 0.6]},
        "variants": ["sp"],
    }
    outcome = run_sweep(
        load_sweep(_study_file(tmp_path, sweep)), tmp_path / "out", scheduler=scheduler, timeseries=True
    )
    assert (outcome.ok, outcome.failed, outcome.error) == (2, 2, 0)
    table = current_table(tmp_path / "out").sort_values("point")
    failed = table[table.status == "failed"]
    assert list(failed["limits.max_solver_steps"]) == [20, 20]
    assert failed["reason"].str.contains("limits.max_solver_steps").all()
    assert failed["elastic_max_abs_x_m"].isna().all() and (failed["solver_steps"] > 0).all()
    ok = table[table.status == "ok"]
    assert ok["elastic_max_abs_x_m"].notna().all() and ok["reason"].isna().all()
    series = sorted((tmp_path / "out" / "timeseries").glob("*.parquet"))  # --timeseries: the ok runs only
    assert [p.name for p in series] == sorted(f"sp-{k[:16]}.parquet" for k in ok["run_key"])
    frame = pd.read_parquet(series[0])
    row = ok[ok.run_key.str.startswith(series[0].stem[3:])].iloc[0]
    assert frame["error_x_m"].abs().max() == pytest.approx(row["tracking_max_abs_run_x_m"], rel=1e-12)
    # issue 23, item 9: peak torques without --timeseries, solver counts as integers
    for i in (1, 2, 3):
        assert row[f"torque_max_abs_run_motor{i}_nm"] == frame[f"tau{i}_nm"].abs().max() > 0
    stored = pd.read_parquet(tmp_path / "out" / "runs.parquet")
    assert all(str(stored[c].dtype) == "Int64" for c in ("solver_steps", "solver_nfev", "solver_njev", "solver_nlu"))
    assert failed["torque_max_abs_run_motor1_nm"].isna().all()


def test_an_interruption_keeps_the_finished_runs(tmp_path, scheduler):
    sweep = {"grid": {"plant.platform_mass_kg": [0.45, 0.55, 0.65]}, "variants": ["bs"]}
    plan = load_sweep(_study_file(tmp_path, sweep))
    seen = []

    def interrupt(row):
        seen.append(row)
        raise KeyboardInterrupt

    outcome = run_sweep(plan, tmp_path / "out", scheduler=scheduler, on_result=interrupt)
    assert outcome.interrupted and outcome.ok == 1 and outcome.not_run == 2
    stored = read_runs(tmp_path / "out")
    assert list(stored["run_key"]) == [seen[0]["run_key"]]
    assert read_manifest(tmp_path / "out")["interrupted"]
    rest = run_sweep(plan, tmp_path / "out", scheduler=scheduler)
    assert (rest.reused, rest.ran, rest.interrupted) == (1, 2, False)
    assert len(current_table(tmp_path / "out")) == 3


def test_unreachable_scheduler_and_a_folder_of_another_kind_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(sweeprun, "CONNECT_TIMEOUT_S", 0.5)
    path = _study_file(tmp_path, {"grid": {"plant.platform_mass_kg": [0.45]}, "variants": ["bs"]})
    result = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "a"), "--scheduler", "tcp://127.0.0.1:9"])
    assert result.exit_code == 2 and "no dask scheduler there" in result.output and "Fix:" in result.output
    assert not (tmp_path / "a").exists()  # no empty runs.parquet/
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "manifest.json").write_text('{"study": "paper", "study_hash": "x"}')
    result = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "b")])
    assert result.exit_code == 2 and "not a sweep's manifest" in result.output
    assert (tmp_path / "b" / "manifest.json").read_text() == '{"study": "paper", "study_hash": "x"}'
    result = runner.invoke(app, ["sweep", "configs/paper.yaml", "--out", str(tmp_path / "c")])
    assert result.exit_code == 2 and "has no sweep section" in result.output


def test_margin_sweep_brackets_the_criterion_and_resumes(tmp_path, scheduler):
    sweep = {
        "margin": {
            "field": "trajectory.displacement[0]",
            "passes_at": 0.002,
            "fails_at": 0.03,
            "criterion": {"kind": "tracking_error", "threshold_m": 1e-3},
            "scale": "linear",
            "tolerance": 0.05,
        },
        "variants": ["bs"],
    }
    plan = load_sweep(_study_file(tmp_path, sweep))
    outcome = run_margin(plan, tmp_path / "out", scheduler=scheduler)
    margins = pd.read_parquet(tmp_path / "out" / "margins.parquet")
    bs = margins.iloc[0]
    assert bs["status"] == "bracketed" and bs["margin"] < bs["fails_at"]
    assert (bs["fails_at"] - bs["margin"]) <= 0.05 * bs["fails_at"]
    table = current_table(tmp_path / "out")
    assert len(table) == bs["probes"] == outcome.ok
    worst = table[["tracking_max_abs_run_x_m", "tracking_max_abs_run_y_m"]].max(axis=1)
    at = dict(zip(table["trajectory.displacement[0]"], worst))
    assert at[bs["margin"]] <= 1e-3 < at[bs["fails_at"]]
    # every probe agrees with the bracket: a longer move, a larger error
    assert all((value <= bs["margin"]) == (error <= 1e-3) for value, error in at.items())
    again = run_margin(plan, tmp_path / "out", scheduler="tcp://127.0.0.1:1")  # every probe reused
    assert again.ran == 0 and again.reused == bs["probes"]
    assert pd.read_parquet(tmp_path / "out" / "margins.parquet").iloc[0]["margin"] == bs["margin"]


def test_linear_poles_margin_brackets_the_analysis_crossing_and_resumes(tmp_path, scheduler):
    """im's margin in the stiffness scale by the linearized loop at the final pose brackets the scale
    where the analysis's locus finds the first pole crossing; its probes' rows keep the column the
    criterion reads, so a second run reuses them all; a probe has no wall-time limit."""
    from pm3rrr.study.run import linear as L
    from pm3rrr.study.sweep.task import LINEAR_COLUMN

    sweep = {
        "margin": {
            "field": "plant.stiffness_scale",
            "passes_at": 0.5,
            "fails_at": 0.1,
            "criterion": {"kind": "linear_poles"},
            "tolerance": 0.05,
        },
        "variants": ["im"],
    }
    plan = load_sweep(_study_file(tmp_path, sweep))
    run_margin(plan, tmp_path / "out", scheduler=scheduler)
    im = pd.read_parquet(tmp_path / "out" / "margins.parquet").iloc[0]
    assert im["status"] == "bracketed" and im["criterion"] == "linear_poles"
    spec = plan.base.controller("im")
    locus = L.stiffness_locus(plan.base, spec, [im["margin"], im["fails_at"]], where="final")
    assert locus.max_real[0] < 0 <= locus.max_real[1] and im["fails_at"] <= locus.crossing <= im["margin"]
    table = current_table(tmp_path / "out")
    assert (
        table[LINEAR_COLUMN].notna().all()
        and ((table[LINEAR_COLUMN] < 0) == (table["plant.stiffness_scale"] >= im["margin"])).all()
    )
    assert (read_runs(tmp_path / "out")["status"] == "ok").all()
    again = run_margin(plan, tmp_path / "out", scheduler="tcp://127.0.0.1:1")  # every probe reused
    assert again.ran == 0 and again.reused == im["probes"]


def test_report_and_compare_read_a_sweep_folder(grid_sweep):
    _, _, plan, outcome = grid_sweep
    folder = outcome.out_dir
    result = runner.invoke(app, ["report", str(folder)])
    assert result.exit_code == 0, result.output
    md = (folder / "report.md").read_text()
    html = (folder / "report.html").read_text()
    assert "elastic max_abs x [mm] per point" in md and "The paper's claims across the sweep" in md
    assert "data:image/png;base64," in html and "http" not in html.split("<body>")[1]
    assert (folder / "figures" / "sweep_heatmaps.png").stat().st_size > 1000  # a 2-field grid
    table = current_table(folder)
    bs = table[(table.point == 0) & (table.variant == "bs")].iloc[0]
    assert f"{bs['elastic_max_abs_x_m'] * 1e3:.4g}" in md  # the value, in mm
    result = runner.invoke(app, ["compare", str(folder)])
    assert result.exit_code == 0 and "sweep tables" in result.output
    assert (folder / "comparison.md").read_text().strip() in result.output


def test_a_monte_carlo_sweep_reports_percentiles_and_claims(tmp_path, scheduler):
    sweep = {
        "random": {
            "samples": 3,
            "seed": 5,
            "fields": {"plant.platform_mass_kg": {"distribution": "uniform", "spread": 0.1}},
        },
        "controller_model": "nominal",
        "variants": ["bs", "sp"],
    }
    plan = load_sweep(_study_file(tmp_path, sweep))
    outcome = run_sweep(plan, tmp_path / "out", scheduler=scheduler)
    assert outcome.ok == 6
    result = runner.invoke(app, ["report", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    md = (tmp_path / "out" / "report.md").read_text()
    assert "Distribution over the samples" in md and "| p5 | p25 | p50 | p75 | p95 |" in md
    assert (tmp_path / "out" / "figures" / "sweep_distributions.png").is_file()
    table = current_table(tmp_path / "out")
    sp = table[table.variant == "sp"]["elastic_max_abs_x_m"].to_numpy() * 1e3
    median_row = next(line for line in md.splitlines() if line.startswith("| elastic max_abs x [mm] | sp | 3 |"))
    assert f"{np.percentile(sp, 50):.4g}" in median_row.split("|")[6]


def test_a_real_scheduler_passes_the_handshake_probe(scheduler):
    from pm3rrr.study.sweep.runner import probe_scheduler

    probe_scheduler(scheduler, timeout_s=5.0)  # raises SweepError if the handshake is not dask's
    probe_scheduler(scheduler.removeprefix("tcp://"), timeout_s=5.0)


def test_the_sweep_report_leads_with_a_summary_and_styles_its_tables(grid_sweep, monkeypatch):
    """Issue 23, item 8: the CSS kept doubled braces (no table rules, no small font), the summary sat
    below five raw tables, the caption and alt text were the key `metrics_vs_field`, every
    reduction panel was titled only "reduction [%]", and the tick labels were tiny."""
    from pm3rrr.study.report import sweepfigures, sweepreport

    folder = grid_sweep[3].out_dir
    sweepreport.write_sweep_report(folder)
    html = (folder / "report.html").read_text()
    style = html.split("<style>", 1)[1].split("</style>", 1)[0]
    assert "{{" not in style and "border-collapse: collapse" in style and "border: 1px solid" in style
    summary, first_table, figure = html.index("<h2>Summary</h2>"), html.index("<table>"), html.index("<figure>")
    assert summary < first_table < figure < html.index("<h2>Details</h2>") < html.index("per point</h3>")
    assert 'alt="metrics_vs_field"' not in html and "<figcaption>metrics_vs_field" not in html
    assert "against plant.platform_mass_kg, one line per variant" in html.split("<figure>", 1)[1]
    assert "claims" in html.split("<h2>Summary</h2>", 1)[1].split("</section>", 1)[0]
    figures = []
    monkeypatch.setattr(sweepfigures, "_png", lambda fig: figures.append(fig) or b"")
    sweepfigures.fig_metric_vs_field(sweepreport.SweepResults(folder))
    (fig,) = figures
    titles = [ax.get_title() for ax in fig.axes]
    reduction_titles = [t for t in titles if "reduction" in t]
    assert len(reduction_titles) == len(sweepreport.HEADLINE) == len(set(reduction_titles))
    assert all(t.startswith(("elastic ", "tracking ")) for t in reduction_titles)
    sizes = {label.get_fontsize() for ax in fig.axes for label in ax.get_xticklabels() + ax.get_yticklabels()}
    assert min(sizes) >= 8


def test_a_margin_on_a_boards_sample_rate_against_the_continuous_run(tmp_path, scheduler):
    """near_continuous on implementation.sample_rate_hz: the continuous run is the reference, each
    probe's row holds the board's metrics, and the bracket agrees with every probe's verdict."""
    data = {
        **copy.deepcopy(SHORT),
        "implementation": {"sample_rate_hz": 10000},
        "sweep": {
            "margin": {
                "field": "implementation.sample_rate_hz",
                "passes_at": 40000,
                "fails_at": 500,
                "criterion": {"kind": "near_continuous", "tolerance": 0.05},
                "tolerance": 0.2,
            },
            "variants": ["bs"],
        },
    }
    path = tmp_path / "rate.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    plan = load_sweep(path)
    run_margin(plan, tmp_path / "out", scheduler=scheduler)
    bs = pd.read_parquet(tmp_path / "out" / "margins.parquet").iloc[0]
    assert bs["status"] == "bracketed" and 500 < bs["fails_at"] < bs["margin"] < 40000
    table = current_table(tmp_path / "out")
    assert (table["evaluation"] == "radau5/compiled").all()
    assert (table["torque_saturated_fraction_motor1"] == 0).all()  # the board's metrics are in the rows
    from pm3rrr.study.definitions.study import load_study
    from pm3rrr.study.run import engine

    continuous = load_study(path).model_copy(update={"implementation": None})
    reference = engine.run_variant(continuous, continuous.controller("bs")).timeseries
    t_m = np.sqrt(np.trapezoid((reference["error_x_m"] ** 2 + reference["error_y_m"] ** 2), reference["t_s"]) / 0.06)
    rows = dict(zip(table["implementation.sample_rate_hz"], table["tracking_mean_translation_m"]))
    for rate, value in rows.items():
        assert (rate >= bs["margin"]) <= (value <= 1.05 * t_m)  # where it holds, t_M is within 5 %
    assert rows[500] > rows[40000] > 0.99 * t_m  # the slow end is worse; the fast end near continuous


def test_a_board_rows_noise_equals_a_separate_run_of_the_point_exactly(tmp_path, scheduler):
    """The same noise seed in a sweep row and in `pm3rrr run` of that point: the same metrics, to the bit."""
    data = {
        **copy.deepcopy(SHORT),
        "implementation": {"sample_rate_hz": 10000, "noise_seed": 4, "gauges": {"noise_rms_per_m": 1e-4}},
        "sweep": {"grid": {"implementation.gauges.noise_rms_per_m": [1e-4, 1e-3]}, "variants": ["sp"]},
    }
    path = tmp_path / "noise.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    plan = load_sweep(path)
    outcome = run_sweep(plan, tmp_path / "out", scheduler=scheduler)
    table = current_table(outcome.out_dir)
    assert len(table) == 2 and set(table["status"]) == {"ok"}
    point = plan.points[1]
    point_file = tmp_path / "point.yaml"
    point_file.write_text(yaml.safe_dump(point.study.model_dump(mode="json")))
    result = runner.invoke(
        app, ["run", str(point_file), "--out", str(tmp_path / "run"), "--no-report", "--variant", "sp"]
    )
    assert result.exit_code == 0, result.output
    metrics = pd.read_parquet(tmp_path / "run" / "metrics.parquet")
    assert set(metrics.variant) == {"sp"}
    assert set(metrics.signal) == {"tracking", "elastic", "torque", "observer"}
    row = table.query("point == 1").iloc[0]
    for m in metrics.itertuples():
        stored = row[metric_column(m.signal, m.metric, m.direction, m.unit)]
        assert stored == m.value or (np.isnan(stored) and np.isnan(m.value)), m
    assert table.query("point == 0").iloc[0]["observer_estimation_rms_xf2"] < row["observer_estimation_rms_xf2"]
