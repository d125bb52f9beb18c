"""FMI rules and bounds of the FMUs that issue 23 (item 6) found missing: fmi2SetContinuousStates only
in Continuous-Time Mode, a checksum in a serialized FMU state, no log line per Radau sub-step unless
asked for by name, and a wall-clock bound on one fmi2DoStep."""

from __future__ import annotations

import shutil
import time
from ctypes import c_double

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_support import LogCapture, fmu, fmu_dir, rebuild_binary

from pm3rrr.fmu.cosim import TORQUES, Fmu, start

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]


def test_set_continuous_states_is_refused_outside_continuous_time_mode():
    log = LogCapture()
    f = fmu("plant")
    inst = f.instantiate("me", "ModelExchange", log)
    n_x = len(f.description.derivatives)
    x = (c_double * n_x)()
    try:
        start(inst, 1.0)  # event mode after initialization
        inst.getContinuousStates(x, n_x)
        with pytest.raises(FMICallException):
            inst.setContinuousStates(x, n_x)
        assert "fmi2SetContinuousStates must not be called in state 'event mode'" in log.text()
    finally:
        inst.freeInstance()
    inst = f.instantiate("me2", "ModelExchange", log)
    try:
        start(inst, 1.0)
        inst.newDiscreteStates()
        inst.enterContinuousTimeMode()
        inst.getContinuousStates(x, n_x)
        inst.setContinuousStates(x, n_x)  # allowed here
    finally:
        inst.freeInstance()


def test_a_serialized_state_with_any_byte_changed_is_refused():
    log = LogCapture()
    f = fmu("plant")
    inst = f.instantiate("cs", "CoSimulation", log)
    try:
        start(inst, 1.0)
        inst.setReal(f.vrs(TORQUES), [0.5, -0.3, 0.2])
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        serialized = bytes(inst.serializeFMUstate(inst.getFMUstate()))
        restored = inst.deSerializeFMUstate(serialized)  # the original loads
        inst.setFMUstate(restored)
        rng = np.random.default_rng(23)
        positions = sorted({0, 100, len(serialized) // 2, len(serialized) - 1, *rng.integers(0, len(serialized), 12)})
        for position in positions:
            damaged = bytearray(serialized)
            damaged[position] ^= 1 << int(rng.integers(0, 8))
            with pytest.raises(FMICallException):
                inst.deSerializeFMUstate(bytes(damaged))
            inst.reset()
            start(inst, 1.0)
        assert "checksum does not match" in log.text()
    finally:
        inst.freeInstance()


def _plant_run(log: LogCapture, categories: list[str]) -> None:
    f = fmu("plant")
    inst = f.instantiate("logged", "CoSimulation", log)
    try:
        inst.setDebugLogging(True, categories)
        start(inst, 1.0)
        for k in range(100):  # 0.1 s at 1 ms: 2,000 sub-steps of 5e-5 s
            inst.setReal(f.vrs(TORQUES), [0.5, -0.3, 0.2])
            inst.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    finally:
        inst.freeInstance()


def test_logging_on_does_not_log_every_sub_step_unless_asked_by_name():
    every = LogCapture()
    _plant_run(every, [])  # all categories, as libcosim turns logging on
    assert len(every.messages) < 20, every.messages[:5]
    substeps = LogCapture()
    _plant_run(substeps, ["logSubsteps"])
    assert sum("Radau sub-step" in m for m in substeps.messages) == 2000


def test_one_do_step_stops_at_the_wall_clock_bound(tmp_path):
    """An fmi2DoStep that would take hours (1e9 sub-steps) returns fmi2Error after the bound (built here
    with a bound of 0.5 s instead of the shipped 30 s)."""
    folder = rebuild_binary(
        fmu_dir() / "plant.fmu", tmp_path / "plant", optimisation="-O0", defines=("PM3RRR_DOSTEP_MAX_WALL_S=0.5",)
    )
    shutil.make_archive(str(tmp_path / "bounded"), "zip", folder)
    (tmp_path / "bounded.zip").rename(tmp_path / "bounded.fmu")
    f = Fmu.open(tmp_path / "bounded.fmu")
    log = LogCapture()
    inst = f.instantiate("bounded", "CoSimulation", log)
    try:
        inst.setReal(f.vrs(["cs_max_substep_s", "cs_max_substeps"]), [1e-9, 1e12])
        start(inst, 10.0)
        begin = time.monotonic()
        with pytest.raises(FMICallException):
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)
        elapsed = time.monotonic() - begin
    finally:
        inst.freeInstance()
    assert 0.4 < elapsed < 10.0
    assert "gave up at t = " in log.text() and "0.5 s of wall-clock time" in log.text()


def test_fmu_build_for_win64_without_mingw_is_a_message(monkeypatch, tmp_path):
    from typer.testing import CliRunner

    from pm3rrr.cli.main import app
    from pm3rrr.fmu import platforms

    monkeypatch.setattr(platforms, "MINGW_COMPILER", "x86_64-no-such-mingw32-gcc")
    result = CliRunner().invoke(
        app, ["fmu", "build", "configs/paper.yaml", "--out", str(tmp_path / "fmu"), "--platforms", "linux64,win64"]
    )
    assert result.exit_code == 2, result.output
    message = " ".join(result.output.split())
    assert "cross-compiled with mingw-w64, but x86_64-no-such-mingw32-gcc is not on PATH" in message
    assert "apt-get install mingw-w64" in message and not (tmp_path / "fmu").exists()
    result = CliRunner().invoke(app, ["fmu", "build", "configs/paper.yaml", "--platforms", "linux64,darwin64"])
    assert result.exit_code == 2 and "unknown darwin64" in " ".join(result.output.split())
