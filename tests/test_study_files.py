"""Bad study files: a clear message naming file and field, exit code 2, nothing written."""

import math

import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.definitions.study import StudyError, load_study

runner = CliRunner()


def _paper():
    return yaml.safe_load(open("configs/paper.yaml"))


def _singular_start():
    lb, r_p, reach = 0.375, 0.065, 0.4
    return [lb / 2, lb * math.sqrt(3) / 2 - r_p - reach * (1 - 1e-9), 0.0]


BAD = {
    "unknown key": (lambda d: d["simulation"].update(rtoll=1e-6), "simulation.rtoll"),
    "wrong type": (lambda d: d["simulation"].update(t_stop_s="long"), "simulation.t_stop_s"),
    "negative stiffness": (lambda d: d["plant"].update(youngs_modulus_pa=-206e9), "plant.youngs_modulus_pa"),
    "unreachable trajectory": (lambda d: d["trajectory"].update(displacement=[0.5, 0.0, 0.0]), "out of reach"),
    "singular pose": (lambda d: d.update(trajectory={"kind": "hold", "pose": _singular_start()}), "singularity"),
    "unknown comparison": (lambda d: d["comparisons"].append({"better": "im", "baseline": "pd"}), "comparisons"),
    "unknown controller kind": (lambda d: d["controllers"][0].update(kind="pid"), "controllers.0.kind"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_study_file_exits_2_and_writes_nothing(case, tmp_path, monkeypatch):
    data = _paper()
    mutate, expected = BAD[case]
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    message = " ".join(result.output.split())
    assert str(path) in message.replace("\n", "")
    assert expected in message
    assert "Fix" in message
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "results").exists()


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(StudyError, match="no such file"):
        load_study(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(StudyError, match="not valid YAML"):
        load_study(bad)
    result = runner.invoke(app, ["model", "info", str(tmp_path / "nope.yaml")])
    assert result.exit_code == 2


def test_unknown_variant_on_the_command_line(tmp_path):
    result = runner.invoke(app, ["run", "configs/paper.yaml", "--variant", "pid", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "pid" in result.output and not (tmp_path / "o").exists()


def test_schema_is_printed_and_rejects_unknown_keys():
    result = runner.invoke(app, ["schema"])
    assert result.exit_code == 0
    schema = yaml.safe_load(result.output)
    assert schema["additionalProperties"] is False
    assert {"plant", "trajectory", "simulation", "controllers", "comparisons"} <= set(schema["properties"])


def test_the_paper_study_validates_against_the_printed_schema(tmp_path):
    import jsonschema

    schema = yaml.safe_load(runner.invoke(app, ["schema"]).output)
    jsonschema.validate(_paper(), schema)
    bad = _paper()
    bad["plant"]["lenght_m"] = 1.0
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    bad = _paper()
    bad["plant"]["active_length_m"] = {"value": 0.2, "source": "guessed"}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


@pytest.mark.parametrize("path", ["configs/paper.yaml", "configs/ablations.yaml"])
def test_shipped_studies_load(path):
    study = load_study(path)
    assert study.controllers and all(c.name for c in study.controllers)
