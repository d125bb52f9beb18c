"""Software in the loop: each generated module in the engine's own board loop (docs/codegen.md).

The run is the engine's sampled-data loop of configs/digital.yaml (compiled plant, compiled Radau
IIA, the simulated sensors giving counts and codes) with the module's C, compiled from the files
``pm3rrr codegen`` writes, called at every instant in place of the board's controller.  Given the
Newton start the engine's board uses, the double module must reproduce the engine's run exactly:
the torque command at every instant and every metric.  With its own start it must still give the
torque to 1e-12 of its size at every instant on a stable loop.  The float module's metrics are
compared with the double run's, and its loop must stay as stable as the engine's.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.fmu.firmware import sil
from pm3rrr.fmu.firmware.export import write_firmware
from pm3rrr.fmu.firmware.verify import METRIC_BOUND, TORQUE_BOUND, Board
from pm3rrr.study.definitions.study import load_study, load_yaml
from pm3rrr.study.run.batch import compile_study

pytestmark = [
    pytest.mark.gcc,
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]
STUDY = "configs/digital.yaml"
VARIANTS = ("bs", "sp", "im", "im_nc", "im_4k")
OTHER_BOARDS = (Board(4000.0, 0), Board(10000.0, 1), Board(10000.0, 0))


@pytest.fixture(scope="session")
def digital():
    study = load_study(STUDY)
    compile_study(study, list(VARIANTS))
    return study


@pytest.fixture(scope="session")
def build_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.getbasetemp() / "firmware-build"


_ENGINE: dict = {}


def engine(study, name: str) -> sil.LoopRun:
    """The engine's own board run (once per board and variant in the session)."""
    key = (study.digest(), name)
    if key not in _ENGINE:
        _ENGINE[key] = sil.engine_run(study, study.controller(name))
    return _ENGINE[key]


def compared(study, name, out: Path, build_dir: Path, real="double", start="engine") -> sil.Comparison:
    module = write_firmware(study, [name], out, real, STUDY)[0]
    ours = sil.run_sil(study, study.controller(name), module, build_dir, start)
    return sil.compare_runs(study, study.controller(name), "board", real, ours, engine(study, name))


@pytest.mark.parametrize("name", VARIANTS)
def test_the_double_module_reproduces_the_engines_board_run_exactly(digital, name, tmp_path, build_dir):
    c = compared(digital, name, tmp_path, build_dir)
    assert c.status == "ok"
    assert c.torque_rel == 0.0 and c.law_torque_rel == 0.0 and c.metric_rel == 0.0, (c.torque_rel, c.metric_rel)
    assert max(c.columns_rel.values()) == 0.0, {k: v for k, v in c.columns_rel.items() if v}
    assert len(c.metrics) > 30 and c.torque_rel <= TORQUE_BOUND and c.metric_rel <= METRIC_BOUND


@pytest.mark.parametrize("board", OTHER_BOARDS, ids=lambda b: b.folder)
@pytest.mark.parametrize("name", ("bs", "im_4k"))
def test_and_on_a_board_without_delay_and_at_10_khz(digital, board, name, tmp_path, build_dir):
    c = compared(board.of(digital), name, tmp_path, build_dir)
    assert c.status == "ok"
    assert c.torque_rel <= TORQUE_BOUND and c.metric_rel <= METRIC_BOUND, (c.torque_rel, c.metric_rel)


def test_with_its_own_newton_start_the_torque_agrees_to_1e_12_at_every_instant(digital, tmp_path, build_dir):
    """On a drive the module starts its FK from its own last pose, the engine's board from the plant's:
    the converged poses differ in the last bits, and the torque with them."""
    c = compared(digital, "im_4k", tmp_path, build_dir, start="own")
    assert c.status == "ok" and c.stable_module
    assert 0.0 < c.torque_rel <= TORQUE_BOUND, c.torque_rel
    # the integrator's step control turns those bits into differences at its tolerance
    assert c.metric_rel < 1e-6, c.metric_rel


@pytest.mark.parametrize("name", ("bs", "im_4k"))
def test_the_float_module_keeps_every_metric_within_1_percent_and_the_loop_stable(digital, name, tmp_path, build_dir):
    c = compared(digital, name, tmp_path, build_dir, real="float")
    assert c.status == "ok"
    assert c.stable_module == c.stable_engine
    assert 1e-7 < c.metric_rel < 1e-2, c.metrics.sort_values("relative_change").tail()
    assert 1e-6 < c.torque_rel < 0.05
    t_m = c.metrics[(c.metrics.signal == "tracking") & (c.metrics.metric == "mean")]
    assert np.all(t_m.relative_change < 1e-2)


def test_codegen_verify_checks_each_module_and_writes_the_results(tmp_path):
    """The command end to end on a short move: four boards, the Cortex-M build, qemu; exit 0."""
    data = load_yaml(STUDY)
    data["trajectory"] = {**load_yaml("configs/paper.yaml")["trajectory"], "duration_s": 0.02}
    data["simulation"] = {"t_stop_s": 0.03}
    study_file = tmp_path / "short.yaml"
    study_file.write_text(yaml.safe_dump(data))
    out = tmp_path / "fw"
    result = CliRunner().invoke(app, ["codegen", str(study_file), "--variant", "bs", "--out", str(out), "--verify"])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "verification.json").read_text())[0]
    assert report["passed"] and [r["board"] for r in report["sil"] if r["newton_start"] == "engine"] == [
        "4 kHz, delay 1",
        "4 kHz, delay 0",
        "10 kHz, delay 1",
        "10 kHz, delay 0",
    ]
    assert all(r["torque_rel"] == 0 and r["metric_rel"] == 0 for r in report["sil"] if r["newton_start"] == "engine")
    assert (out / "verify" / "10000hz_delay0" / "bs" / "bs_params.c").exists()
    readme = (out / "bs" / "README.md").read_text()
    assert "| 10 kHz, delay 0 | engine | 0 | 0 |" in readme
    if report["target"]:
        assert f"frames {report['target']['stack_bytes']} B" in readme
    assert "software in the loop" in result.output
