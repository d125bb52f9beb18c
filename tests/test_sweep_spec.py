"""The sweep section: parsing, expansion to points, draws, and its errors (no cluster needed)."""

import copy
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

from pm3rrr.study.definitions.schema import study_json_schema
from pm3rrr.study.definitions.study import StudyError, load_study
from pm3rrr.study.definitions.sweepspec import PathProblem, SweepSpec, resolve, set_value
from pm3rrr.study.sweep.plan import load_sweep, point_values, run_key

SHORT = {
    "name": "s",
    "trajectory": {"kind": "poly9", "duration_s": 0.06},
    "simulation": {"t_stop_s": 0.06, "output_step_s": 0.001},
}
VALIDATOR = jsonschema.Draft202012Validator(study_json_schema())


def _write(tmp_path, sweep, **extra) -> Path:
    data = {**copy.deepcopy(SHORT), **extra, "sweep": sweep}
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _error(tmp_path, sweep, **extra) -> str:
    path = _write(tmp_path, sweep, **extra)
    with pytest.raises(StudyError) as info:
        load_sweep(path)
    message = str(info.value)
    assert str(path) in message and "Fix:" in message
    return message


def test_grid_is_the_product_first_field_slowest(tmp_path):
    plan = load_sweep(
        _write(
            tmp_path,
            {"grid": {"plant.platform_mass_kg": {"linspace": [0.25, 1.0, 4]}, "controllers[im].gains.k_f": [40, 60]}},
        )
    )
    assert [p.values["plant.platform_mass_kg"] for p in plan.points] == [0.25, 0.25, 0.5, 0.5, 0.75, 0.75, 1.0, 1.0]
    assert [p.values["controllers[im].gains.k_f"] for p in plan.points] == [40.0, 60.0] * 4
    last = plan.points[-1].study
    assert last.plant.platform_mass_kg == 1.0 and last.controller("im").gains.k_f == 60.0
    assert last.controller("sp").gains.k_f == 60.0 == plan.base.controller("sp").gains.k_f  # only im's changed
    assert plan.variants == ["bs", "sp", "im"] and len(plan.runs()) == 24


def test_logspace_takes_the_values_as_endpoints(tmp_path):
    plan = load_sweep(_write(tmp_path, {"grid": {"plant.stiffness_scale": {"logspace": [0.25, 4.0, 5]}}}))
    assert np.allclose([p.study.plant.stiffness_scale for p in plan.points], [0.25, 0.5, 1.0, 2.0, 4.0])


def test_list_entries_and_model_mismatch_paths(tmp_path):
    plan = load_sweep(
        _write(
            tmp_path,
            {"grid": {"trajectory.displacement[0]": [0.02], "controllers[im].model_mismatch.platform_mass_kg": [0.6]}},
        )
    )
    study = plan.points[0].study
    assert study.trajectory.displacement == (0.02, 0.0, 0.0)
    assert study.controller("im").model_mismatch.given() == {"platform_mass_kg": 0.6}
    assert not study.controller("bs").model_mismatch
    data = plan.base.model_dump(mode="json")
    assert resolve(data, "controllers[im].model_mismatch.platform_mass_kg")[2] == 0.5  # not given: the plant's
    set_value(data, "controllers[1].gains.c1", 7.0)
    assert data["controllers"][1]["gains"]["c1"] == 7.0


def test_controller_model_nominal_keeps_the_controllers_model(tmp_path):
    plan = load_sweep(
        _write(
            tmp_path,
            {
                "random": {
                    "samples": 3,
                    "seed": 4,
                    "fields": {"plant.platform_mass_kg": {"distribution": "uniform", "spread": 0.1}},
                },
                "controller_model": "nominal",
            },
        )
    )
    for point in plan.points:
        mass = point.values["plant.platform_mass_kg"]
        assert 0.45 <= mass <= 0.55 and point.study.plant.platform_mass_kg == mass
        for c in point.study.controllers:
            assert c.model_mismatch.given() == {"platform_mass_kg": 0.5}
            assert c.controller_plant(point.study.plant).platform_mass_kg == 0.5


def test_draws_follow_their_distributions_and_do_not_depend_on_the_count():
    base = load_study("configs/paper.yaml").model_dump(mode="json")
    fields = {
        "plant.platform_mass_kg": {"distribution": "normal", "spread": 0.1},
        "plant.platform_inertia_kg_m2": {"distribution": "lognormal", "spread": 0.2},
        "trajectory.duration_s": {"distribution": "uniform", "spread": 0.01, "relative": False},
        "controllers[im].gains.k_f": {"distribution": "normal", "spread": 5.0, "relative": False, "center": 80.0},
    }
    many = point_values(SweepSpec.model_validate({"random": {"samples": 4000, "seed": 3, "fields": fields}}), base)
    few = point_values(SweepSpec.model_validate({"random": {"samples": 10, "seed": 3, "fields": fields}}), base)
    assert many[:10] == few  # draw i depends on the seed and i only
    other = point_values(SweepSpec.model_validate({"random": {"samples": 10, "seed": 4, "fields": fields}}), base)
    assert other != few
    mass = np.array([v["plant.platform_mass_kg"] for v in many])
    assert abs(mass.mean() - 0.5) < 0.005 and abs(mass.std() - 0.05) < 0.005
    log_inertia = np.log([v["plant.platform_inertia_kg_m2"] for v in many])
    assert abs(log_inertia.mean() - np.log(6.25e-4)) < 0.02 and abs(log_inertia.std() - 0.2) < 0.02
    duration = np.array([v["trajectory.duration_s"] for v in many])
    assert duration.min() >= 0.05 and duration.max() <= 0.07 and abs(duration.std() - 0.02 / np.sqrt(12)) < 5e-4
    k_f = np.array([v["controllers[im].gains.k_f"] for v in many])
    assert abs(k_f.mean() - 80.0) < 0.5 and abs(k_f.std() - 5.0) < 0.5


def test_run_key_depends_only_on_what_the_run_depends_on(tmp_path):
    plan = load_sweep(_write(tmp_path, {"grid": {"controllers[im].gains.k_f": [40, 60]}}))
    a, b = plan.points
    assert run_key(a.study, "bs") == run_key(b.study, "bs")  # im's gain does not change bs's run
    assert run_key(a.study, "im") != run_key(b.study, "im")
    renamed = a.study.model_copy(update={"name": "other", "description": "x"})
    assert run_key(renamed, "im") == run_key(a.study, "im")


def test_run_key_changes_with_the_model_code(tmp_path, monkeypatch):
    """Issue 23, item 2: rows of another pm3rrr version (other model code) were reused on resume."""
    from pm3rrr.study.sweep import plan as plan_module
    from pm3rrr.study.sweep.store import SweepStore, finished_runs

    plan = load_sweep(_write(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4, 0.5]}, "variants": ["bs"]}))
    store = SweepStore(tmp_path / "out", plan.fields)
    for run in plan.runs():  # the rows an older version stored
        store.add({"run_key": run.key, "point": run.point.index, "variant": "bs", "kind": "bs", "status": "ok"})
    store.flush()
    assert {r.key for r in plan.runs()} == set(finished_runs(tmp_path / "out"))
    monkeypatch.setattr(plan_module, "source_hash", lambda: "0123456789abcdef")  # the upgraded model code
    upgraded = load_sweep(tmp_path / "sweep.yaml")
    assert not {r.key for r in upgraded.runs()} & set(finished_runs(tmp_path / "out"))


def test_sweep_section_does_not_change_the_study_hash(tmp_path):
    with_sweep = load_study(_write(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4]}}))
    (tmp_path / "plain.yaml").write_text(yaml.safe_dump(SHORT))
    assert with_sweep.digest() == load_study(tmp_path / "plain.yaml").digest()
    assert "sweep" not in with_sweep.model_dump()


@pytest.mark.parametrize(
    "sweep, expected",
    [
        (
            {"grid": {"plant.platfrom_mass_kg": [0.4]}},
            ["sweep.grid.plant.platfrom_mass_kg", "not a field", "platform_mass_kg"],
        ),
        ({"grid": {"controllers[pid].gains.k_f": [1.0]}}, ["no entry named 'pid'", "known: bs, sp, im"]),
        ({"grid": {"controllers[im].switching": [1.0]}}, ["is str, not a number"]),
        ({"grid": {"trajectory.displacement[3]": [0.01]}}, ["out of range"]),
        ({"grid": {"plant.platform_mass_kg.value": [0.4]}}, ["not a field"]),
        ({"grid": {"plant..x": [0.4]}}, ["is not a name"]),
        ({"grid": {"controllers[bs].gains.k_f": [40.0]}}, ["gains.k_f is not a field"]),
        (
            {"grid": {"plant.platform_mass_kg": {"linspace": [-0.5, 0.5, 3]}}},
            [
                "sweep point 0 (plant.platform_mass_kg = -0.5)",
                "plant.platform_mass_kg",
                "positive",
                "change the range of sweep.grid.plant.platform_mass_kg",
            ],
        ),
        ({"grid": {"trajectory.duration_s": [0.0505]}}, ["sweep point 0", "does not divide"]),
        ({"grid": {"plant.stiffness_scale": {"logspace": [0.0, 4.0, 3]}}}, ["logspace needs positive"]),
        ({"grid": {"plant.stiffness_scale": {"linspace": [1.0, 4.0, 0]}}}, ["num = 0 values"]),
        ({"grid": {"plant.stiffness_scale": []}}, ["0 values"]),
        (
            {"grid": {"plant.passive_length_m": [0.05]}},
            ["sweep point 0 (plant.passive_length_m = 0.05)", "trajectory:", "out of reach"],
        ),
        ({"grid": {"trajectory.displacement[0]": [0.3]}}, ["sweep point 0", "trajectory:"]),
        (
            {"grid": {"plant.stiffness_scale": {"linspace": [1.0, 4.0, 1001]}}},
            ["num = 1001 values", "between 1 and 1000"],
        ),
        (
            {
                "grid": {"plant.stiffness_scale": [1.0]},
                "random": {
                    "samples": 2,
                    "fields": {"plant.stiffness_scale": {"distribution": "normal", "spread": 0.1}},
                },
            },
            ["gives grid, random"],
        ),
        ({"variants": ["bs"]}, ["gives none of grid, random, margin"]),
        ({"grid": {"plant.stiffness_scale": [1.0]}, "variants": ["pid"]}, ["sweep.variants", "'pid'"]),
        (
            {
                "grid": {
                    "plant.stiffness_scale": {"linspace": [1, 2, 1000]},
                    "plant.platform_mass_kg": [0.4, 0.45, 0.5, 0.55],
                }
            },
            ["12000 runs", "sweep.max_runs = 10000"],
        ),
        (
            {"random": {"samples": 0, "fields": {"plant.stiffness_scale": {"distribution": "normal", "spread": 0.1}}}},
            ["sweep.random.samples"],
        ),
        (
            {"random": {"samples": 2, "fields": {"plant.stiffness_scale": {"distribution": "cauchy", "spread": 0.1}}}},
            ["distribution", "allowed values"],
        ),
        ({"grid": {"controllers[im].gains.k_f": [50.0]}, "controller_model": "nominal"}, ["no plant field is swept"]),
        (
            {
                "margin": {
                    "field": "plant.stiffness_scale",
                    "passes_at": 1.0,
                    "fails_at": 1.0,
                    "criterion": {"kind": "solver_fails"},
                }
            },
            ["equals passes_at"],
        ),
        (
            {
                "margin": {
                    "field": "plant.stiffness_scale",
                    "passes_at": 1.0,
                    "fails_at": -1.0,
                    "criterion": {"kind": "solver_fails"},
                }
            },
            ["log-scale search needs positive ends"],
        ),
        (
            {
                "margin": {
                    "field": "plant.stiffness_scale",
                    "passes_at": 1.0,
                    "fails_at": 0.1,
                    "criterion": {"kind": "tracking_error"},
                }
            },
            ["needs a threshold", "threshold_m"],
        ),
        (
            {
                "margin": {
                    "field": "plant.stiffnes_scale",
                    "passes_at": 1.0,
                    "fails_at": 0.1,
                    "criterion": {"kind": "solver_fails"},
                }
            },
            ["sweep.margin.field", "not a field"],
        ),
        ({"grid": {"plant.stiffness_scale": [1.0]}, "max_run": 3}, ["sweep.max_run", "remove the key"]),
    ],
)
def test_sweep_errors_name_the_field_and_the_fix(tmp_path, sweep, expected):
    sweep = {k: v for k, v in sweep.items() if v is not None}
    message = _error(tmp_path, sweep)
    for part in expected:
        assert part in message, message


def test_max_runs_can_be_raised(tmp_path):
    plan = load_sweep(
        _write(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4, 0.5]}, "variants": ["bs"], "max_runs": 2})
    )
    assert len(plan.runs()) == 2
    message = _error(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4, 0.5]}, "variants": ["bs"], "max_runs": 1})
    assert "2 runs" in message and "raise sweep.max_runs" in message


def test_path_grammar_errors():
    data = load_study("configs/paper.yaml").model_dump(mode="json")
    for bad in ("plant.", "controllers[im", "plant.platform_mass_kg[0]"):
        with pytest.raises(PathProblem):
            resolve(data, bad)


SCHEMA_CASES = {
    "grid": (
        {"grid": {"plant.platform_mass_kg": {"linspace": [0.25, 1.0, 4]}, "controllers[im].gains.k_f": [1.0]}},
        True,
    ),
    "random": (
        {
            "random": {
                "samples": 5,
                "seed": 1,
                "fields": {"plant.platform_mass_kg": {"distribution": "lognormal", "spread": 0.1}},
            },
            "controller_model": "nominal",
        },
        True,
    ),
    "margin": (
        {
            "margin": {
                "field": "plant.stiffness_scale",
                "passes_at": 1.0,
                "fails_at": 0.1,
                "criterion": {"kind": "residual_to_move_peak", "growth_factor": 2.0},
            }
        },
        True,
    ),
    "unknown sweep key": ({"grid": {"plant.platform_mass_kg": [0.5]}, "seed": 3}, False),
    "unknown distribution": (
        {"random": {"samples": 5, "fields": {"plant.platform_mass_kg": {"distribution": "cauchy", "spread": 0.1}}}},
        False,
    ),
    "negative spread": (
        {"random": {"samples": 5, "fields": {"plant.platform_mass_kg": {"distribution": "normal", "spread": -0.1}}}},
        False,
    ),
    "grid value not a number": ({"grid": {"plant.platform_mass_kg": ["heavy"]}}, False),
    "unknown criterion": (
        {
            "margin": {
                "field": "plant.stiffness_scale",
                "passes_at": 1.0,
                "fails_at": 0.1,
                "criterion": {"kind": "looks_fine"},
            }
        },
        False,
    ),
}


@pytest.mark.parametrize("case", sorted(SCHEMA_CASES))
def test_schema_and_loader_agree_on_the_sweep_section(case, tmp_path):
    sweep, valid = SCHEMA_CASES[case]
    path = _write(tmp_path, sweep)
    data = yaml.safe_load(path.read_text())
    assert VALIDATOR.is_valid(data) is valid
    try:
        load_sweep(path)
        loaded = True
    except StudyError:
        loaded = False
    assert loaded is valid


def test_worker_count_is_checked_before_anything_runs(tmp_path):
    from typer.testing import CliRunner

    from pm3rrr.cli.main import app

    path = _write(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4]}})
    for bad in ("0", "257"):
        result = CliRunner().invoke(app, ["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", bad])
        assert result.exit_code == 2 and "use between 1 and 256 worker processes" in result.output
    assert not (tmp_path / "o").exists()


def _load_error(tmp_path, sweep, **extra) -> str:
    with pytest.raises(StudyError) as info:
        load_sweep(_write(tmp_path, sweep, **extra))
    return " ".join(str(info.value).split())


def test_sweep_sections_that_would_mislead_are_refused(tmp_path):
    """Issue 23, item 5: each was accepted before."""
    message = _load_error(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4]}, "variants": ["bs", "bs"]})
    assert "sweep.variants: 'bs' given more than once" in message and "Fix: name each variant once" in message
    message = _load_error(tmp_path, {"grid": {}})
    assert "sweep.grid: names no field" in message and "Fix: give at least one field path" in message
    message = _load_error(
        tmp_path,
        {
            "grid": {
                "plant.platform_mass_kg": {"linspace": [0.3, 0.8, 1000]},
                "plant.stiffness_scale": {"linspace": [0.5, 2.0, 1000]},
                "controllers[im].gains.k_f": {"linspace": [40, 80, 10]},
            },
            "max_runs": 10**8,
        },
    )
    assert "100000000 is above the ceiling of 100000 runs" in message and "Fix: split the sweep" in message


@pytest.mark.parametrize("spread, relative", [(800.0, True), (1.5, True), (2.0, False)])
def test_a_lognormal_spread_that_draws_absurd_values_is_refused(tmp_path, spread, relative):
    sweep = {
        "random": {
            "samples": 5,
            "fields": {"plant.platform_mass_kg": {"distribution": "lognormal", "spread": spread, "relative": relative}},
        }
    }
    message = _load_error(tmp_path, sweep)
    assert "sweep.random.fields.plant.platform_mass_kg: a lognormal spread of" in message
    assert "Fix: use a spread of at most 1" in message


def test_a_lognormal_within_the_bound_is_planned(tmp_path):
    sweep = {
        "random": {"samples": 5, "fields": {"plant.platform_mass_kg": {"distribution": "lognormal", "spread": 1.0}}}
    }
    masses = [p.values["plant.platform_mass_kg"] for p in load_sweep(_write(tmp_path, sweep)).points]
    assert len(masses) == 5 and all(0.5 / 60 < m < 0.5 * 60 for m in masses)


def test_planning_reports_progress(tmp_path):
    seen = []
    plan = load_sweep(
        _write(tmp_path, {"grid": {"plant.platform_mass_kg": {"linspace": [0.3, 0.8, 450]}}, "variants": ["bs"]}),
        lambda done, total: seen.append((done, total)),
    )
    assert len(plan.points) == 450 and seen == [(200, 450), (400, 450), (450, 450)]


def test_a_second_different_sweep_into_one_folder_keeps_the_first_plan(tmp_path):
    """Issue 23, item 5: two different sweeps into one folder left only the last plan in the manifest."""
    from pm3rrr.study.output.outdir import OutputError
    from pm3rrr.study.sweep.runner import SweepOutcome, planned_entry, sweep_manifest
    from pm3rrr.study.sweep.store import SweepStore, check_sweep_dir, read_manifest

    out = tmp_path / "out"

    def record(plan):
        store = SweepStore(out, plan.fields)
        store.write_manifest(sweep_manifest(plan, SweepOutcome(out), [planned_entry(r) for r in plan.runs()]))

    first = load_sweep(_write(tmp_path, {"grid": {"plant.platform_mass_kg": [0.4, 0.5]}, "variants": ["bs"]}))
    record(first)
    record(first)  # the same sweep again (a resume): no earlier plan
    assert read_manifest(out)["previous_plans"] == []
    second = load_sweep(_write(tmp_path, {"grid": {"plant.stiffness_scale": [0.5, 2.0]}, "variants": ["bs"]}))
    assert check_sweep_dir(out, second.base.name) == out.resolve()
    record(second)
    manifest = read_manifest(out)
    assert manifest["fields"] == ["plant.stiffness_scale"]
    (earlier,) = manifest["previous_plans"]
    assert earlier["fields"] == ["plant.platform_mass_kg"]
    assert [e["key"] for e in earlier["planned"]] == [r.key for r in first.runs()]
    record(second)
    assert len(read_manifest(out)["previous_plans"]) == 1
    with pytest.raises(OutputError, match="holds the sweep of the study 's'; the runs of 'other' would mix"):
        check_sweep_dir(out, "other")


def test_the_10k_monte_carlo_draws_what_montecarlo_mismatch_draws_over_10000_plants():
    """configs/montecarlo_10k.yaml: 10,000 plants x bs, im, im_nc, im_4k on the paper's move, the same
    fields and spreads as montecarlo_mismatch.yaml, the nominal controller model, within its run limit."""
    from pm3rrr.study.definitions.study import load_study

    big, small = load_study("configs/montecarlo_10k.yaml"), load_study("configs/montecarlo_mismatch.yaml")
    paper = load_study("configs/paper.yaml")
    assert big.sweep is not None and small.sweep is not None
    assert big.sweep.random is not None and small.sweep.random is not None
    assert big.sweep.random.samples == 10_000 and big.sweep.controller_model == "nominal"
    assert big.sweep.random.fields == small.sweep.random.fields
    assert [c.name for c in big.controllers] == ["bs", "im", "im_nc", "im_4k"]
    assert big.sweep.max_runs >= 4 * big.sweep.random.samples
    assert big.simulation == paper.simulation  # the move: the paper's (its start to the last bit of 187.5/sqrt 3 mm)
    assert big.trajectory.displacement == paper.trajectory.displacement
    assert big.trajectory.duration_s == paper.trajectory.duration_s
    np.testing.assert_allclose(big.trajectory.start, paper.trajectory.start, rtol=1e-15, atol=1e-16)
