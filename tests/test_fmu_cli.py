"""`pm3rrr fmu build/check`: bad options are exit 2 with a fix, before any work (issue 10, item 19)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from pm3rrr.cli.main import app

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]

runner = CliRunner()
STUDY = "configs/paper.yaml"


def test_build_with_an_unknown_variant_exits_2_with_a_fix(tmp_path):
    out = tmp_path / "fmu"
    result = runner.invoke(app, ["fmu", "build", STUDY, "--variant", "nope", "--out", str(out)])
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert "--variant 'nope' is not a controller of this study" in text and "Fix: use one of bs, sp, im, im_nc" in text
    assert "Traceback" not in result.output and not out.exists()  # nothing was built


@pytest.mark.parametrize(
    "args,words",
    [
        (["--step", "-1"], "--step -1.0: a communication step must be a positive finite number"),
        (["--step", "nan"], "--step nan: a communication step must be a positive finite number"),
        (["--coupling", "bogus"], "--coupling 'bogus' is unknown. Fix: use one of"),
        (["--variant", "nope"], "--variant 'nope' is not a controller of this study. Fix"),
    ],
)
def test_check_rejects_bad_options_before_any_work(tmp_path, args, words):
    out = tmp_path / "fmu"
    result = runner.invoke(app, ["fmu", "check", STUDY, "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    assert words in " ".join(result.output.split())
    assert not out.exists()  # no FMU was built, no open-loop check was run
