"""Strict numbers in study files (issue 32): a YAML boolean is not a number, a string is not a number
and "nan"/"inf" are not finite, in every section, by one rule (study/model/record.py); the bounds'
fixes state the bound; the robust section's messages name its own fields.  Each case failed before:
pydantic's lax mode took `true` as 1 and "nan" as NaN."""

from __future__ import annotations

import copy
import typing

import pytest
import yaml
from pydantic import BaseModel
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.definitions.study import Study, StudyError, load_study, parse_study
from pm3rrr.study.model.record import StudyRecord, number_problem

runner = CliRunner()
DIGITAL = yaml.safe_load(open("configs/digital.yaml"))
TUNED = yaml.safe_load(open("configs/tuned.yaml"))
SWEEP = yaml.safe_load(open("configs/sweep_payload.yaml"))


def _set(data: dict, path: str, value) -> dict:
    data = copy.deepcopy(data)
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node.setdefault(key, {})
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return data


CASES = [
    # (base, path, value, the field the message names, the problem)
    (DIGITAL, "implementation.sample_rate_hz", True, "implementation.sample_rate_hz", "true is a boolean"),
    (DIGITAL, "implementation.delay_samples", True, "implementation.delay_samples", "true is a boolean"),
    (DIGITAL, "implementation.sample_rate_hz", "nan", "implementation.sample_rate_hz", "'nan' is not a finite"),
    (DIGITAL, "implementation.noise_seed", False, "implementation.noise_seed", "false is a boolean"),
    (DIGITAL, "implementation.gauges.noise_rms_per_m", "inf", "gauges.noise_rms_per_m", "'inf' is not a finite"),
    (DIGITAL, "implementation.actuators.torque_limit_nm", "-Infinity", "torque_limit_nm", "is not a finite"),
    (DIGITAL, "implementation.encoder.counts_per_rev", True, "encoder.counts_per_rev", "true is a boolean"),
    (DIGITAL, "plant.platform_mass_kg", "nan", "plant.platform_mass_kg", "'nan' is not a finite"),
    (DIGITAL, "plant.platform_mass_kg", {"value": True}, "plant.platform_mass_kg.value", "true is a boolean"),
    (DIGITAL, "plant.platform_joint_angles_deg", [210.0, True, 90.0], "platform_joint_angles_deg.1", "boolean"),
    (DIGITAL, "controllers.1.gains.k_f", "60", "controllers.1.gains.k_f", "'60' is a string, not a number"),
    (DIGITAL, "controllers.1.observer", 1, "controllers.1.observer", "1 is not a boolean"),
    (DIGITAL, "simulation.rtol", "1e-6", "simulation.rtol", "is a string, not a number"),
    (DIGITAL, "limits.max_solver_steps", True, "limits.max_solver_steps", "true is a boolean"),
    (DIGITAL, "condition_limit", False, "condition_limit", "false is a boolean"),
    (TUNED, "tune.objectives.0.tracking_mean_translation_m", "nan", "tracking_mean_translation_m", "'nan' is not"),
    (TUNED, "tune.objectives.0.tracking_mean_translation_m", "inf", "tracking_mean_translation_m", "'inf' is not"),
    (TUNED, "tune.objectives.0.elastic_mean_translation_m", True, "elastic_mean_translation_m", "boolean"),
    (TUNED, "tune.constraints.metrics", {"elastic_max_abs_x_m": "nan"}, "elastic_max_abs_x_m", "'nan' is not"),
    (TUNED, "tune.penalty", "inf", "tune.penalty", "'inf' is not a finite"),
    (TUNED, "tune.trials", True, "tune.trials", "true is a boolean"),
    (TUNED, "tune.seed", "7", "tune.seed", "'7' is a string"),
    (TUNED, "tune.gains.bs.c1.low", "nan", "c1.low", "'nan' is not a finite"),
    (TUNED, "tune.robust.samples", True, "robust.samples", "true is a boolean"),
    (
        TUNED,
        "tune.robust.fields",
        {"plant.platform_mass_kg": {"distribution": "uniform", "spread": "nan"}},
        "platform_mass_kg.spread",
        "'nan' is not a finite",
    ),
    (SWEEP, "sweep.grid", {"plant.platform_mass_kg": [0.25, True]}, "plant.platform_mass_kg.1", "true is a boolean"),
]


@pytest.mark.parametrize("base, path, value, field, problem", CASES, ids=[f"{c[1]}={c[2]!r}" for c in CASES])
def test_a_boolean_a_string_or_a_non_finite_number_is_refused_naming_the_field(base, path, value, field, problem):
    with pytest.raises(StudyError) as caught:
        parse_study(_set(base, path, value), "bad.yaml", check_path=False)
    message = " ".join(str(caught.value).split())
    assert "bad.yaml" in message and field in message and problem in message and "Fix:" in message, message
    assert "less than or equal" not in message and "greater than" not in message  # not a range error


def test_every_numeric_field_of_every_section_follows_the_rule():
    """Walk every typed record reachable from Study: each is a StudyRecord, so no section is left lax."""
    seen: set[type] = set()

    def records(annotation) -> list[type]:
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return [annotation]
        return [r for arg in typing.get_args(annotation) for r in records(arg)]

    todo: list[type] = [Study]
    while todo:
        model = todo.pop()
        if model in seen:
            continue
        seen.add(model)
        assert issubclass(model, StudyRecord), f"{model.__name__} is not a StudyRecord: its numbers are lax"
        todo += [r for f in model.model_fields.values() for r in records(f.annotation)]
    names = {m.__name__ for m in seen}
    assert {"ImplementationSpec", "GaugeSpec", "SweepSpec", "TuneSpec", "RobustSpec", "LimitsSpec"} <= names
    assert {"PlantParameters", "Gains", "ControllerSpec", "SimulationSpec", "MarginCriterion"} <= names


def test_the_rule_itself():
    assert number_problem(float, True)[1] == "true is a boolean, not a number"
    assert number_problem(float | None, "NaN")[1] == "'NaN' is not a finite number"
    assert number_problem(typing.Literal[0, 1], True) is not None  # delay_samples: true is not 1
    assert number_problem(tuple[float, float], [1.0, float("inf")])[0] == [1]
    assert number_problem(dict[str, float], {"a": 1.0, "b": "-inf"})[0] == ["b"]
    assert number_problem(bool, True) is None and number_problem(str, "nan") is None
    assert number_problem(int | typing.Literal["auto"], "auto") is None  # a string the type admits
    assert number_problem(float, 1) is None and number_problem(float, 2.5) is None


def test_exponents_without_a_dot_are_numbers(tmp_path):
    """YAML 1.1 (PyYAML) reads 1e-8 as a string; with strict numbers that would be refused."""
    text = open("configs/paper.yaml").read().replace("rtol: 1.0e-6", "rtol: 1e-8")
    assert "rtol: 1e-8" in text
    path = tmp_path / "paper.yaml"
    path.write_text(text)
    assert load_study(path).simulation.rtol == 1e-8
    quoted = tmp_path / "quoted.yaml"
    quoted.write_text(text.replace("rtol: 1e-8", 'rtol: "1e-8"'))
    with pytest.raises(StudyError, match="simulation.rtol: '1e-8' is a string, not a number"):
        load_study(quoted)


@pytest.mark.parametrize(
    "path, value, fix",
    [
        ("implementation.encoder.counts_per_rev", 1, "use a value of at least 2"),
        ("implementation.gauges.adc_bits", 0, "use a value of at least 2"),
        ("implementation.gauges.adc_bits", 33, "use a value of at most 32"),
        ("implementation.sample_rate_hz", 0.0, "use a positive value"),
        ("implementation.gauges.noise_rms_per_m", -1.0, "use a value that is not negative"),
    ],
)
def test_a_bound_broken_states_the_bound_in_the_fix(path, value, fix):
    with pytest.raises(StudyError) as caught:
        parse_study(_set(DIGITAL, path, value), "bad.yaml", check_path=False)
    assert f"Fix: {fix}" in str(caught.value), str(caught.value)


def test_a_tuned_gain_as_robust_field_names_the_robust_section(tmp_path):
    data = copy.deepcopy(TUNED)
    data["tune"]["robust"]["fields"] = {"controllers[im].gains.k_f": {"distribution": "uniform", "spread": 0.1}}
    path = tmp_path / "t.yaml"
    path.write_text(yaml.safe_dump(data))
    result = runner.invoke(app, ["tune", str(path), "--out", str(tmp_path / "out"), "--no-compile"])
    text = " ".join(result.output.split())
    assert result.exit_code == 2 and "tune.robust.controller_model" in text and "sweep." not in text, text
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "path, value, words",
    [
        ("implementation.sample_rate_hz", True, "implementation.sample_rate_hz: true is a boolean"),
        ("implementation.delay_samples", True, "implementation.delay_samples: true is a boolean"),
    ],
)
def test_the_cli_exits_2_and_writes_nothing(tmp_path, path, value, words):
    study_file = tmp_path / "board.yaml"
    study_file.write_text(yaml.safe_dump(_set(DIGITAL, path, value)))
    out = tmp_path / "out"
    result = runner.invoke(app, ["run", str(study_file), "--out", str(out), "--no-report"])
    assert result.exit_code == 2 and words in " ".join(result.output.split()), result.output
    assert not out.exists()
