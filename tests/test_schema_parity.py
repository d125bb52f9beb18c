"""The JSON Schema of study files and the loader give the same verdict (issue 12, schema parity)."""

import copy
import json
from pathlib import Path

import jsonschema
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.definitions.schema import study_json_schema
from pm3rrr.study.definitions.study import StudyError, load_study

runner = CliRunner()
SCHEMA_FILE = Path("configs/study.schema.json")
PAPER = yaml.safe_load(open("configs/paper.yaml"))
VALIDATOR = jsonschema.Draft202012Validator(study_json_schema())


def _controller(d, name):
    return next(c for c in d["controllers"] if c["name"] == name)


#: name -> mutation of the paper's study; each breaks one thing a JSON Schema can express
BROKEN = {
    "negative mass": lambda d: d["plant"].update(platform_mass_kg=-0.5),
    "list for a scalar": lambda d: d["plant"].update(platform_mass_kg=[0.5]),
    "string for a number": lambda d: d["simulation"].update(rtol="tight"),
    "unknown top-level key": lambda d: d.update(nmae="x"),
    "unknown plant key": lambda d: d["plant"].update(lenght_m=0.2),
    "record typo": lambda d: d["plant"].update(platform_mass_kg={"value": 0.5, "sorce": "paper"}),
    "record without value": lambda d: d["plant"].update(platform_mass_kg={"source": "paper"}),
    "record negative value": lambda d: d["plant"].update(platform_mass_kg={"value": -0.5, "source": "paper"}),
    "record list for a scalar": lambda d: d["plant"].update(platform_mass_kg={"value": [0.5, 0.6]}),
    "record wrong length": lambda d: d["plant"].update(platform_joint_angles_deg={"value": [210.0, 330.0]}),
    "record unknown source": lambda d: d["plant"].update(platform_mass_kg={"value": 0.5, "source": "guessed"}),
    "working mode not a sign": lambda d: d["plant"].update(working_mode=[1, 2, 1]),
    "mismatch unknown key": lambda d: _controller(d, "im").update(model_mismatch={"platform_mass_kgg": 0.6}),
    "mismatch negative": lambda d: _controller(d, "im").update(model_mismatch={"platform_mass_kg": -0.6}),
    "mismatch list for a scalar": lambda d: _controller(d, "im").update(model_mismatch={"platform_mass_kg": [1]}),
    "bs with observer": lambda d: _controller(d, "bs").update(observer=True),
    "bs with switching": lambda d: _controller(d, "bs").update(switching="sign"),
    "bs with stiffness_cancelling": lambda d: _controller(d, "bs").update(stiffness_cancelling=False),
    "bs with epsilon_sq_scale": lambda d: _controller(d, "bs").update(epsilon_sq_scale=2.0),
    "bs with a fast gain": lambda d: _controller(d, "bs").update(gains={"k_f": 10.0}),
    "unknown controller kind": lambda d: _controller(d, "bs").update(kind="pid"),
    "unknown gain": lambda d: _controller(d, "im").update(gains={"k_x": 1.0}),
    "negative gain": lambda d: _controller(d, "im").update(gains={"c1": -1.0}),
    "controller name with a slash": lambda d: _controller(d, "im").update(name="a/b"),
    "study name too long": lambda d: d.update(name="n" * 65),
    "two-entry start pose": lambda d: d["trajectory"].update(start=[0.1875, 0.108]),
    "unknown trajectory kind": lambda d: d["trajectory"].update(kind="spline"),
    "unknown solver": lambda d: d["simulation"].update(method="RK45"),
    "negative limit": lambda d: d.update(limits={"max_solver_steps": -1}),
    "unknown limit": lambda d: d.update(limits={"max_steps": 10}),
    "fractional sample limit": lambda d: d.update(limits={"max_output_samples": 10.5}),
    "no controllers": lambda d: d.update(controllers=[]),
    "condition limit below 1": lambda d: d.update(condition_limit=0.5),
    "board rate zero": lambda d: d.update(implementation={"sample_rate_hz": 0}),
    "board delay 2": lambda d: d.update(implementation={"sample_rate_hz": 4000, "delay_samples": 2}),
    "board negative noise": lambda d: d.update(
        implementation={"sample_rate_hz": 4000, "gauges": {"noise_rms_per_m": -1e-3}}
    ),
    "board torque limit zero": lambda d: d.update(
        implementation={"sample_rate_hz": 4000, "actuators": {"torque_limit_nm": 0}}
    ),
    "board unknown discretization": lambda d: d.update(
        implementation={"sample_rate_hz": 4000, "observer_discretization": "rk4"}
    ),
    "board unknown key": lambda d: d.update(implementation={"sample_rate_hz": 4000, "rate_hz": 1}),
    "bs with an observer discretization": lambda d: (
        d.update(implementation={"sample_rate_hz": 4000}),
        _controller(d, "bs").update(observer_discretization="tustin"),
    ),
}

VALID = {
    "paper": lambda d: None,
    "record with note": lambda d: d["plant"].update(platform_mass_kg={"value": 0.6, "note": "heavier"}),
    "mismatch": lambda d: _controller(d, "im").update(model_mismatch={"platform_mass_kg": 0.6}),
    "sp with fast settings": lambda d: _controller(d, "sp").update(observer=False, switching="sign"),
    "bs with slow gains": lambda d: _controller(d, "bs").update(gains={"c1": 40.0, "c2": 40.0}),
    "limits": lambda d: d.update(limits={"max_solver_steps": 1000, "max_wall_time_s": 5.0}),
    "board": lambda d: d.update(implementation=yaml.safe_load(open("configs/digital.yaml"))["implementation"]),
    "board with a variant's discretization": lambda d: (
        d.update(implementation={"sample_rate_hz": 4000}),
        _controller(d, "im").update(observer_discretization="tustin"),
    ),
}


@pytest.mark.parametrize("path", sorted(Path("configs").glob("*.yaml")))
def test_every_shipped_study_validates_against_the_schema(path):
    errors = sorted(VALIDATOR.iter_errors(yaml.safe_load(path.read_text())), key=str)
    assert not errors, f"{path}: {errors[0].message}"


def _verdicts(mutate, tmp_path):
    data = copy.deepcopy(PAPER)
    mutate(data)
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    schema_ok = VALIDATOR.is_valid(data)
    try:
        load_study(path)
        loader_ok = True
    except StudyError:
        loader_ok = False
    return schema_ok, loader_ok


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_schema_and_loader_both_reject(case, tmp_path):
    assert _verdicts(BROKEN[case], tmp_path) == (False, False)


@pytest.mark.parametrize("case", sorted(VALID))
def test_schema_and_loader_both_accept(case, tmp_path):
    assert _verdicts(VALID[case], tmp_path) == (True, True)


def test_schema_declares_its_dialect_and_id():
    schema = study_json_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"]
    jsonschema.Draft202012Validator.check_schema(schema)


def test_shipped_schema_file_is_the_printed_schema():
    printed = runner.invoke(app, ["schema"]).output
    assert json.loads(printed) == json.loads(SCHEMA_FILE.read_text()), (
        "configs/study.schema.json is stale: regenerate it with `pm3rrr schema > configs/study.schema.json`"
    )


@pytest.mark.parametrize("path", sorted(Path("configs").glob("*.yaml")))
def test_shipped_configs_carry_the_editor_line(path):
    first = path.read_text().splitlines()[0]
    assert first.startswith("# yaml-language-server: $schema=")
    target = first.split("$schema=", 1)[1].strip()
    assert (path.parent / target).resolve() == SCHEMA_FILE.resolve()
    assert VALIDATOR.is_valid(yaml.safe_load(path.read_text()))


def test_bs_settings_message_names_the_setting_and_the_fix(tmp_path):
    data = copy.deepcopy(PAPER)
    _controller(data, "bs").update(observer=True)
    path = tmp_path / "bs.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(StudyError) as info:
        load_study(path)
    message = str(info.value)
    assert str(path) in message and "controllers.0" in message and "observer" in message
    assert "kind bs" in message and "Fix: remove observer" in message
