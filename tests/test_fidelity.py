"""The fidelity study: plants in the study file, one results folder per plant, the summary, and the
controllers reading the richer plant's gauges through the same wiring."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.study import StudyError, load_study, parse_study
from pm3rrr.study.model.plant import gauge_readings
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.report.fidelity import SUMMARY_JSON, SUMMARY_MD, amplitude_spectrum, plant_study, run_fidelity
from pm3rrr.study.run.engine import LoopEvaluator, run_variant
from pm3rrr.study.systems.compiler import load_functions

runner = CliRunner()


def short_study(**changes) -> dict:
    """The paper's study, bs and sp only, over a 20 ms move (the fidelity pipeline, not the physics)."""
    data = yaml.safe_load(open("configs/fidelity.yaml"))
    data["trajectory"]["duration_s"] = 0.02
    data["simulation"].update(t_stop_s=0.02, output_step_s=1e-3)
    data["controllers"] = [c for c in data["controllers"] if c["name"] in ("bs", "sp")]
    data["comparisons"] = [{"better": "sp", "baseline": "bs"}]
    data["plants"] = [
        {"name": "one", "modes_per_link": 1},
        {"name": "two_fs", "modes_per_link": 2, "foreshortening": True},
    ]
    data.update(changes)
    return data


def test_fidelity_config_loads_with_its_six_plants():
    study = load_study("configs/fidelity.yaml")
    assert [(p.modes_per_link, p.foreshortening) for p in study.plants] == [
        (n, fs) for n in (1, 2, 3) for fs in (False, True)
    ]
    assert [c.name for c in study.controllers] == ["bs", "sp", "im", "im_nc"]
    sub = plant_study(study, study.plants[3])
    assert (sub.plant.modes_per_link, sub.plant.foreshortening, sub.plants) == (2, True, [])
    assert sub.name == "fidelity_modes2_fs" and sub.plant.to_vector().tolist() == study.plant.to_vector().tolist()


@pytest.mark.parametrize(
    "change, field",
    [
        ({"plants": [{"name": "a", "modes_per_link": 5}]}, "plants.0.modes_per_link"),
        ({"plants": [{"name": "a"}, {"name": "a"}]}, "plants"),
        ({"plants": [{"name": "x" * 60}]}, "plants.0.name"),
        ({"plants": [{"name": "a", "foreshortening": "maybe"}]}, "plants.0.foreshortening"),
        ({"plants": [{"name": f"p{k}"} for k in range(13)]}, "plants"),
    ],
)
def test_bad_plants_are_refused_naming_the_field(change, field):
    with pytest.raises(StudyError, match=field.replace(".", r"\.")):
        parse_study(short_study(**change), "fidelity.yaml")


def test_bad_plant_options_are_refused_naming_the_field():
    data = short_study()
    data["plant"]["modes_per_link"] = 0
    with pytest.raises(StudyError, match=r"plant\.modes_per_link"):
        parse_study(data, "fidelity.yaml")
    data["plant"]["modes_per_link"] = {"value": 2, "source": "paper"}  # an option, not a sourced number
    with pytest.raises(StudyError, match=r"plant\.modes_per_link"):
        parse_study(data, "fidelity.yaml")


@pytest.mark.slow
def test_the_controller_reads_the_gauges_of_the_richer_plant():
    study = plant_study(parse_study(short_study()), parse_study(short_study()).plants[1])
    spec = study.controller("sp")
    bound = closed_loop_system(study, spec)
    system = bound.system
    assert system.n_states == 18 + 6
    loop = LoopEvaluator(bound, load_functions(system))
    x = np.zeros(system.n_states)
    x[0:3] = study.trajectory.build().start
    x[3:9] = [0.1, -0.2, 0.05, 0.01, 0.02, -0.03]
    x[12:18] = [1.0, 2.0, -1.0, 5.0, -4.0, 3.0]
    out = loop.outputs(0.0, x)
    np.testing.assert_allclose(out["plant.m"], gauge_readings(x[3:9], 2), rtol=1e-15)
    np.testing.assert_allclose(out["plant.m_dot"], gauge_readings(x[12:18], 2), rtol=1e-15)
    assert np.abs(out["plant.m"] - x[3:6]).max() > 1e-3  # the second mode is in the measurement


@pytest.mark.slow
def test_run_fidelity_writes_a_folder_per_plant_and_the_summary(tmp_path):
    study = parse_study(short_study())
    outcome = run_fidelity(study, tmp_path / "out", report=False)
    assert set(outcome.outcomes) == {"one", "two_fs"} and not outcome.interrupted
    # issue 32: each plant's loops are compiled like `pm3rrr run`'s (on first use), and the outcome says so
    assert [r.evaluation for o in outcome.outcomes.values() for r in o.runs] == ["radau5/compiled"] * 4
    assert all(not c.interpreted and "compiled" in c.summary() for c in outcome.compiled.values())
    for plant in ("one", "two_fs"):
        manifest = json.loads((tmp_path / "out" / plant / "manifest.json").read_text())
        assert manifest["study"] == f"fidelity_{plant}" and set(manifest["variants"]) == {"bs", "sp"}
    info = json.loads((tmp_path / "out" / "two_fs" / "manifest.json").read_text())["model_info"]
    assert len(info["frequencies_motors_locked_hz"]) == 6 and info["structure"]["foreshortening"] is True
    # the plant "one" is the paper's plant: the same metrics as a plain run of the study
    plain = parse_study({**short_study(), "plants": []})
    runs = [run_variant(plain, c) for c in plain.controllers]
    import pandas as pd

    ours = study_metrics(pd.concat([r.timeseries for r in runs]), plain).set_index(
        ["variant", "signal", "metric", "direction"]
    )["value"]
    written = pd.read_parquet(tmp_path / "out" / "one" / "metrics.parquet").set_index(
        ["variant", "signal", "metric", "direction"]
    )["value"]
    np.testing.assert_allclose(written.loc[ours.index].to_numpy(), ours.to_numpy(), rtol=1e-12)
    summary = json.loads((tmp_path / "out" / SUMMARY_JSON).read_text())
    claims = summary["tables"]["claims"]
    assert claims["columns"] == ["claim", "one", "two_fs"] and claims["rows"][-1][0] == "claims that hold"
    peaks = summary["tables"]["peak_elastic"]["rows"]
    assert [(r[0], r[1]) for r in peaks] == [("bs", "one"), ("bs", "two_fs"), ("sp", "one"), ("sp", "two_fs")]
    text = (tmp_path / "out" / SUMMARY_MD).read_text()
    assert "fidelity_figures/spectrum_two_fs.png" in text
    assert (tmp_path / "out" / "fidelity_figures" / "spectrum_two_fs.png").stat().st_size > 1000


def test_spectrum_finds_a_sine_at_its_frequency_and_amplitude():
    t = np.arange(0, 0.1, 1e-4)
    freq, amp = amplitude_spectrum(t, 0.3 * np.sin(2 * np.pi * 470.0 * t) + 2.0)
    assert abs(freq[np.argmax(amp)] - 470.0) <= 10.0
    assert amp.max() == pytest.approx(0.3, rel=0.1)


def test_cli_fidelity_refuses_a_study_without_plants(tmp_path):
    result = runner.invoke(app, ["fidelity", "configs/paper.yaml", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "plants" in result.output
    assert not (tmp_path / "o").exists()


def test_cli_fidelity_refuses_an_unknown_plant(tmp_path):
    result = runner.invoke(
        app, ["fidelity", "configs/fidelity.yaml", "--plant", "modes9", "--out", str(tmp_path / "o")]
    )
    assert result.exit_code == 2 and "modes9" in result.output and "modes3_fs" in result.output
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.fmu
def test_plant_fmu_definition_exports_the_richer_plant():
    """The plant FMU's states come from the plant's table and its functions are the richer plant's (the C
    code is generated from these functions, as for the paper's plant)."""
    from pm3rrr.fmu.study_fmus import plant_definition
    from pm3rrr.study.model.plant import PlantModel, plant_states

    study = load_study("configs/fidelity.yaml")
    sub = plant_study(study, study.plants[3])  # 2 modes, foreshortening
    defn = plant_definition(sub)
    assert [v.name for v in defn.states] == [s.name for s in plant_states(2)]
    assert "2 modes, foreshortening" in defn.description
    plant = PlantModel(sub.plant)
    rng = np.random.default_rng(5)
    x = plant.rest_state(sub.trajectory.build().start)
    x[3:9] = rng.normal(size=6) * 0.1
    x[9:] = rng.normal(size=9)
    tau = rng.normal(size=3)
    p = [v.start for v in defn.parameters]
    xdot = np.asarray(defn.functions["ode"](0.0, x, tau, p, [])).ravel()
    np.testing.assert_allclose(xdot, plant.derivative(x, tau), rtol=1e-12, atol=1e-12 * np.abs(xdot).max())
    y = np.asarray(defn.functions["outputs"](0.0, x, tau, p, [])[0]).ravel()
    names = [v.name for v in defn.outputs]
    np.testing.assert_allclose(y[names.index("m[1]") : names.index("m[1]") + 3], gauge_readings(x[3:9], 2), rtol=1e-14)
