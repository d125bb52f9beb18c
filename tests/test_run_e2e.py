"""A short end-to-end `pm3rrr run` / `pm3rrr compare`: files, schema, metrics, MCAP, determinism."""

import json

import jsonschema
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml
from mcap.reader import make_reader
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.output.read import load_results
from pm3rrr.study.output.write import write_results
from pm3rrr.study.run import batch, engine
from pm3rrr.study.run import columns as C
from pm3rrr.study.systems import compiler
from pm3rrr.study.systems.solver import SolverFailure, integrate

pytestmark = [pytest.mark.slow]

runner = CliRunner()
VARIANTS = ["bs", "sp", "im"]


@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    data = yaml.safe_load(open("configs/paper.yaml"))
    data["name"] = "short"
    data["trajectory"].update(displacement=[0.01, 0.0, 0.0], duration_s=0.02)
    data["simulation"].update(t_stop_s=0.03)
    data["controllers"] = [c for c in data["controllers"] if c["name"] in VARIANTS]
    data["comparisons"] = [c for c in data["comparisons"] if c["better"] in VARIANTS and c["baseline"] in VARIANTS]
    path = tmp_path_factory.mktemp("study") / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def results_dir(short_study, tmp_path_factory):
    out = tmp_path_factory.mktemp("results") / "short"
    result = runner.invoke(app, ["run", str(short_study), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_files_and_schema(results_dir, short_study):
    res = load_results(results_dir)
    ts = res.timeseries
    assert list(ts.columns) == C.timeseries_columns()
    assert sorted(ts.variant.unique()) == sorted(VARIANTS)
    assert len(ts) == len(VARIANTS) * 301
    assert ts.drop(columns=[c for c in ts.columns if "hat" in c or "manifold" in c]).notna().all().all()
    units = json.loads(pq.read_schema(results_dir / "timeseries.parquet").metadata[b"pm3rrr.units"])
    assert units["pose_x_m"] == "m" and units["tau1_nm"] == "N.m"
    m = res.metrics
    assert list(m.columns) == C.METRIC_COLUMNS
    assert len(m) == len(VARIANTS) * 2 * (3 * 4 + 2)
    manifest = res.manifest
    study = load_study(short_study)
    for name in VARIANTS:
        info = manifest["variants"][name]
        assert info["status"] == "ok"
        assert info["solver"]["steps"] > 0 and info["solver"]["nfev"] > 0 and info["solver"]["wall_time_s"] > 0
        assert info["compiled"] is compiler.is_compiled(closed_loop_system(study, study.controller(name)).system)
        assert info["evaluation"] == ("radau5/compiled" if info["compiled"] else "Radau/interpreted")
        assert info["solver"]["method"] == info["evaluation"].split("/")[0]
    assert len(manifest["study_hash"]) == 64
    assert manifest["package_versions"]["casadi"]
    assert set(res.comparisons.better) <= set(VARIANTS)
    assert {"quantity", "paper", "ours", "agrees", "note"} <= set(res.paper_comparison.columns)


def test_metrics_agree_with_the_time_series(results_dir):
    res = load_results(results_dir)
    ts, m = res.timeseries, res.metrics
    bs_run = ts[ts.variant == "bs"]
    bs = bs_run[bs_run.t_ns <= 20_000_000]  # the exact time key: t_d = 0.02 s
    assert list(bs_run["sample"]) == list(range(len(bs_run))) and len(bs) == 201

    def metric(name):
        sel = m[(m.variant == "bs") & (m.signal == "elastic") & (m.metric == name) & (m.direction == "x")]
        return float(sel.value.iloc[0])

    assert metric("max_abs") == pytest.approx(np.abs(bs.elastic_x_m).max())
    assert metric("max_abs_run") == pytest.approx(np.abs(bs_run.elastic_x_m).max())
    # elastic displacement really is p - FK_rigid(theta), and the error p - Xd
    np.testing.assert_allclose(ts.elastic_x_m, ts.pose_x_m - ts.rigid_x_m, atol=1e-15)
    np.testing.assert_allclose(ts.error_y_m, ts.pose_y_m - ts.ref_y_m, atol=1e-15)
    # the torque is the sum of its parts
    np.testing.assert_allclose(ts.tau1_nm, ts.tau0_1_nm + ts.eps2_tau2_1_nm + ts.tauf_1_nm, rtol=1e-9, atol=1e-9)


def test_mcap_messages_validate_against_their_schemas(results_dir):
    with open(results_dir / "im.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        assert topics == {f"/{g}" for g in C.GROUPS} | {"/mechanism"}
        validators, counts, last = {}, {}, {}
        for schema, channel, message in reader.iter_messages():
            if channel.topic not in validators:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                validators[channel.topic] = jsonschema.Draft202012Validator(json.loads(schema.data))
            payload = json.loads(message.data)
            validators[channel.topic].validate(payload)
            assert message.log_time >= last.get(channel.topic, -1)
            last[channel.topic] = message.log_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert set(counts.values()) == {301}
    assert last["/mechanism"] == 30_000_000  # 0.03 s in ns


def test_compare_prints_and_writes_markdown(results_dir):
    result = runner.invoke(app, ["compare", str(results_dir)])
    assert result.exit_code == 0, result.output
    text = (results_dir / "comparison.md").read_text()
    assert "## Paper versus ours" in text and "agrees" in text
    assert "im vs bs" in text


def test_runs_are_deterministic(short_study):
    study = load_study(short_study)
    a = batch.run_study(study, ["sp"])
    b = batch.run_study(study, ["sp"])
    pd.testing.assert_frame_equal(a[0].timeseries, b[0].timeseries, check_exact=True)


def test_a_failed_variant_does_not_lose_the_others(short_study, tmp_path, monkeypatch):
    study = load_study(short_study)
    real = engine.solve_loop

    def flaky(study, loop, *args, **kw):  # whichever integrator the loop gets (compiled or not)
        if loop.system.name == "loop_bs":
            raise SolverFailure("Radau failed at t = 0.0123 s: test", 0.0123, ["x_m"], None)
        return real(study, loop, *args, **kw)

    monkeypatch.setattr(engine, "solve_loop", flaky)
    runs = batch.run_study(study, ["bs", "sp"])
    assert [r.status for r in runs] == ["failed", "ok"]
    assert runs[0].failed_at_s == pytest.approx(0.0123)
    out = write_results(study, runs, tmp_path / "r")
    res = load_results(out)
    assert set(res.timeseries.variant) == {"sp"}
    assert res.manifest["variants"]["bs"]["status"] == "failed"
    assert "0.0123" in res.manifest["variants"]["bs"]["error"]


def test_rerun_is_atomic_and_keeps_what_the_user_had(short_study, tmp_path):
    study = load_study(short_study)
    runs = batch.run_study(study, ["bs"])
    out = write_results(study, runs, tmp_path / "r")
    (out / "my_notes.txt").write_text("keep me")
    first = (out / "manifest.json").read_text()
    write_results(study, runs, out)
    assert (out / "my_notes.txt").read_text() == "keep me"
    assert (tmp_path / "r.previous" / "manifest.json").read_text() == first
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folders left


def test_solver_failure_names_time_and_state():
    with pytest.raises(SolverFailure) as info:
        integrate(
            lambda t, x: x**2,
            None,
            np.array([1.0, 0.0]),
            2.0,
            method="Radau",
            rtol=1e-6,
            atol=1e-9,
            state_names=("blows_up", "calm"),
        )
    assert 0.9 < info.value.t_fail_s < 1.0 + 1e-6  # x' = x^2 from 1 blows up at t = 1
    assert info.value.diverged[0] == "blows_up"


def test_the_manifest_s_model_info_is_computed_once_per_plant_and_then_read_from_the_cache(tmp_path, monkeypatch):
    from pm3rrr.study.model import modelinfo
    from pm3rrr.study.model.modelinfo import model_info
    from pm3rrr.study.model.parameters import PlantParameters
    from pm3rrr.study.output import write as results

    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path / "cache"))
    built = []
    monkeypatch.setattr(modelinfo, "model_info", lambda plant: built.append(plant) or model_info(plant))
    plant = PlantParameters()
    first = results.cached_model_info(plant)
    assert first == model_info(plant) and len(built) == 1
    assert results.cached_model_info(plant) == first and len(built) == 1  # read, not built
    heavier = plant.scaled(platform_mass_kg=0.6)
    assert results.cached_model_info(heavier) == model_info(heavier) and len(built) == 2  # another key
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path / "a-file"))
    (tmp_path / "a-file").write_text("not a folder")  # a cache that cannot be written is passed over
    assert results.cached_model_info(plant) == first and len(built) == 3
