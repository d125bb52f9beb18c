"""Robust FMUs: bad values and call sequences give fmi2Error with a message; instances are
independent; reset and FMU states restore what they should; no leaks (valgrind)."""

from __future__ import annotations

import shutil
import subprocess
import zipfile
from ctypes import POINTER, c_double, c_int, c_size_t, c_void_p

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_support import TEST_VARIANT, LogCapture, fmu, fmu_dir

from pm3rrr.fmu.cosim import TORQUES, start

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]

POSE = ["pose_x", "pose_y", "pose_phi", "theta_dot[1]", "m[2]"]


def _instance(name="plant", kind="CoSimulation", logger=None):
    f = fmu(name)
    return f, f.instantiate(f"test_{name}", kind, logger)


def _run(f, inst, torques, step=1e-3, first=0):
    out = []
    for k, tau in enumerate(torques, start=first):
        inst.setReal(f.vrs(TORQUES), list(tau))
        inst.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
        out.append(inst.getReal(f.vrs(POSE)))
    return np.array(out)


TAU = [(10.0 * np.sin(k / 3), -8.0, 5.0 * np.cos(k / 2)) for k in range(10)]


def test_nan_input_is_an_error_with_a_message():
    log = LogCapture()
    f, inst = _instance(logger=log)
    try:
        start(inst, 1.0)
        with pytest.raises(FMICallException):
            inst.setReal(f.vrs(["tau[2]"]), [float("nan")])
        assert "tau[2]" in log.text() and "NaN" in log.text()
        with pytest.raises(FMICallException):  # the instance is in the error state now
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    finally:
        inst.freeInstance()


@pytest.mark.parametrize(
    "name,value,word",
    [
        ("youngs_modulus_pa", float("inf"), "infinite"),
        ("active_length_m", -0.2, "outside"),
        ("working_mode[1]", 3.0, "outside"),
    ],
)
def test_bad_parameters_are_errors(name, value, word):
    log = LogCapture()
    f, inst = _instance(logger=log)
    try:
        with pytest.raises(FMICallException):
            inst.setReal(f.vrs([name]), [value])
        assert name in log.text() and word in log.text()
    finally:
        inst.freeInstance()


def test_infinite_controller_input_is_an_error():
    log = LogCapture()
    f, inst = _instance(TEST_VARIANT, logger=log)
    try:
        with pytest.raises(FMICallException):
            inst.setReal(f.vrs(["theta[1]"]), [float("inf")])
        assert "theta[1]" in log.text()
    finally:
        inst.freeInstance()


def test_wrong_call_sequences_are_errors():
    log = LogCapture()
    f, inst = _instance(logger=log)
    try:
        with pytest.raises(FMICallException):  # before initialization
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        assert "fmi2DoStep" in log.text() and "instantiated" in log.text()
        inst.reset()
        start(inst, 0.01)
        with pytest.raises(FMICallException):  # fixed parameter after initialization
            inst.setReal(f.vrs(["platform_mass_kg"]), [1.0])
        inst.reset()
        start(inst, 0.01)
        inst.setReal(f.vrs(["cs_max_substep_s"]), [1e-4])  # tunable: allowed between steps
        with pytest.raises(FMICallException):  # outputs cannot be set
            inst.setReal(f.vrs(["pose_x"]), [0.0])
        inst.reset()
        start(inst, 0.01)
        with pytest.raises(FMICallException):  # not at the FMU's time
            inst.doStep(currentCommunicationPoint=0.5, communicationStepSize=1e-3)
        inst.reset()
        start(inst, 0.01)
        with pytest.raises(FMICallException):  # beyond the stop time
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.02)
        inst.reset()
        start(inst, 0.01)
        get_derivatives = inst.dll.fmi2GetDerivatives  # a Model Exchange call on a Co-Simulation instance
        get_derivatives.argtypes, get_derivatives.restype = [c_void_p, POINTER(c_double), c_size_t], c_int
        status = get_derivatives(inst.component, (c_double * 12)(), 12)
        assert status == 3 and "fmi2GetDerivatives must not be called" in log.text()
    finally:
        inst.freeInstance()


def test_two_instances_do_not_interfere():
    f, solo = _instance()
    try:
        start(solo, 1.0)
        expected = _run(f, solo, TAU)
    finally:
        solo.freeInstance()
    _, a = _instance()
    _, b = _instance()
    try:
        start(a, 1.0)
        start(b, 1.0)
        rest = b.getReal(f.vrs(POSE))
        got = []
        for k, tau in enumerate(TAU):  # interleaved: b is driven with zero torque
            a.setReal(f.vrs(TORQUES), list(tau))
            b.setReal(f.vrs(TORQUES), [0.0, 0.0, 0.0])
            a.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
            b.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
            got.append(a.getReal(f.vrs(POSE)))
        np.testing.assert_array_equal(np.array(got), expected)
        np.testing.assert_allclose(b.getReal(f.vrs(POSE)), rest, atol=1e-15)
    finally:
        a.freeInstance()
        b.freeInstance()


def test_reset_restores_the_initial_state():
    f, inst = _instance()
    try:
        inst.setReal(f.vrs(["initial_x_m"]), [0.19])
        start(inst, 1.0)
        initial = inst.getReal(f.vrs(POSE))
        first = _run(f, inst, TAU)
        assert np.max(np.abs(first[-1] - initial)) > 1e-4
        inst.reset()
        start(inst, 1.0)
        after_reset = inst.getReal(f.vrs(POSE))
        assert after_reset[0] == float(f.description.modelVariables[f.refs["initial_x_m"]].start)  # start values back
        inst.reset()
        inst.setReal(f.vrs(["initial_x_m"]), [0.19])
        start(inst, 1.0)
        np.testing.assert_array_equal(inst.getReal(f.vrs(POSE)), initial)
        np.testing.assert_array_equal(_run(f, inst, TAU), first)
    finally:
        inst.freeInstance()


def test_fmu_state_round_trip():
    f, inst = _instance()
    try:
        start(inst, 1.0)
        _run(f, inst, TAU[:5])
        saved = inst.getFMUState()
        later = _run(f, inst, TAU[5:], first=5)
        inst.setFMUState(saved)
        np.testing.assert_array_equal(_run(f, inst, TAU[5:], first=5), later)
        inst.freeFMUState(saved)
    finally:
        inst.freeInstance()


LEAK_DRIVER = r"""
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"
static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...) {}
int main(int argc, char **argv) {
    void *lib = dlopen(argv[1], RTLD_NOW);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    fmi2InstantiateTYPE *inst = dlsym(lib, "fmi2Instantiate");
    fmi2FreeInstanceTYPE *freei = dlsym(lib, "fmi2FreeInstance");
    fmi2SetupExperimentTYPE *setup = dlsym(lib, "fmi2SetupExperiment");
    fmi2EnterInitializationModeTYPE *enter = dlsym(lib, "fmi2EnterInitializationMode");
    fmi2ExitInitializationModeTYPE *exit_ = dlsym(lib, "fmi2ExitInitializationMode");
    fmi2SetRealTYPE *setr = dlsym(lib, "fmi2SetReal");
    fmi2GetRealTYPE *getr = dlsym(lib, "fmi2GetReal");
    fmi2DoStepTYPE *step = dlsym(lib, "fmi2DoStep");
    fmi2GetFMUstateTYPE *gets = dlsym(lib, "fmi2GetFMUstate");
    fmi2FreeFMUstateTYPE *frees = dlsym(lib, "fmi2FreeFMUstate");
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2ValueReference tau = (fmi2ValueReference)atoi(argv[3]), out = (fmi2ValueReference)atoi(argv[4]);
    for (int k = 0; k < 20; ++k) {
        fmi2Component c = inst("leak", k % 2 ? fmi2CoSimulation : fmi2ModelExchange, argv[2], "", &cb, 0, 0);
        if (!c) return 3;
        if (k % 2) {
            double v = 1.0, y, nan_ = NAN;
            fmi2FMUstate s = NULL;
            setup(c, 0, 0, 0.0, 0, 0.0); enter(c); exit_(c);
            setr(c, &tau, 1, &v);
            for (int i = 0; i < 3; ++i) step(c, i * 1e-4, 1e-4, 1);
            getr(c, &out, 1, &y);
            gets(c, &s); frees(c, &s);
            if (setr(c, &tau, 1, &nan_) != fmi2Error) return 4;
        }
        freei(c);
    }
    dlclose(lib);
    return 0;
}
"""


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_no_leaks_over_instantiate_free_cycles(tmp_path):
    f = fmu("plant")
    with zipfile.ZipFile(fmu_dir() / "plant.fmu") as zf:
        zf.extractall(tmp_path)
    (tmp_path / "driver.c").write_text(LEAK_DRIVER)
    subprocess.run(
        [
            "gcc",
            "-g",
            "-O0",
            f"-I{tmp_path / 'sources'}",
            str(tmp_path / "driver.c"),
            "-o",
            str(tmp_path / "driver"),
            "-ldl",
            "-lm",
        ],
        check=True,
    )
    proc = subprocess.run(
        [
            "valgrind",
            "--leak-check=full",
            "--errors-for-leak-kinds=definite,indirect",
            "--error-exitcode=99",
            str(tmp_path / "driver"),
            str(tmp_path / "binaries" / "linux64" / "plant.so"),
            f.description.guid,
            str(f.refs["tau[1]"]),
            str(f.refs["pose_x"]),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "definitely lost: 0 bytes" in proc.stderr or "no leaks are possible" in proc.stderr


# --- issue 10: items 7, 20, 21, 22 -----------------------------------------------------------------


def test_huge_communication_step_is_refused_with_the_limit_named():
    """Item 7: doStep with h = 1e5 s (2e9 sub-steps) or 2e5 s (past INT_MAX) is fmi2Error with a message
    naming the overridable limit; raising the limit lets a long step through."""
    for h in (1e5, 2e5, 1e300):
        log = LogCapture()
        f, inst = _instance(logger=log)
        try:
            inst.setupExperiment(startTime=0.0)  # no stop time: only the sub-step limit stands in the way
            inst.enterInitializationMode()
            inst.exitInitializationMode()
            with pytest.raises(FMICallException):
                inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
            assert "cs_max_substeps" in log.text() and "sub-steps" in log.text(), log.text()
            assert inst.getReal(f.vrs(["pose_x"]))[0] == float(
                f.description.modelVariables[f.refs["initial_x_m"]].start
            )
        finally:
            inst.freeInstance()
    log = LogCapture()
    f, inst = _instance(logger=log)
    try:
        start(inst, 1.0)
        inst.setReal(f.vrs(["cs_max_substeps"]), [10.0])
        with pytest.raises(FMICallException):  # 1e-3 s needs 20 sub-steps of 5e-5 s
            inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        assert "more than the limit cs_max_substeps = 10" in log.text()
        inst.reset()
        start(inst, 1.0)
        inst.setReal(f.vrs(["cs_max_substeps"]), [20.0])
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)  # within the raised limit
    finally:
        inst.freeInstance()
    var = {v.name: v for v in f.description.modelVariables}["cs_max_substeps"]
    assert var.variability == "tunable" and float(var.start) == 1e6 and var.unit == "1"


def test_fmu_state_of_another_fmu_does_not_load():
    """Item 20: a plant state into the controller (and back), raw or serialized, is refused."""
    log = LogCapture()
    fp, plant = _instance()
    fc, ctrl = _instance(TEST_VARIANT, logger=log)
    try:
        start(plant, 1.0)
        start(ctrl, 1.0)
        plant_state = plant.getFMUState()
        with pytest.raises(FMICallException):
            ctrl.setFMUState(plant_state)
        assert "saved by another FMU" in log.text() and "GUID" in log.text()
        serialized = plant.serializeFMUstate(plant_state)
        ctrl.reset()
        with pytest.raises(FMICallException):
            ctrl.deSerializeFMUstate(serialized)
        assert "another FMU" in log.text()
        plant.freeFMUState(plant_state)
        ctrl.reset()
        start(ctrl, 1.0)
        ctrl_state = ctrl.getFMUState()
        plant_log = LogCapture()
        _, plant2 = _instance(logger=plant_log)
        try:
            with pytest.raises(FMICallException):
                plant2.setFMUState(ctrl_state)
            assert "saved by another FMU" in plant_log.text()
        finally:
            plant2.freeInstance()
        ctrl.freeFMUState(ctrl_state)
    finally:
        plant.freeInstance()
        ctrl.freeInstance()


def test_calls_after_free_instance_are_detected(capfd):
    """Item 21: a second fmi2FreeInstance and a call after it are detected (magic number): no crash,
    fmi2Error, a message on stderr (the importer's logger went with the instance)."""
    f, inst = _instance()
    start(inst, 1.0)
    component = inst.component
    free = inst.dll.fmi2FreeInstance
    free.argtypes, free.restype = [c_void_p], None
    do_step = inst.dll.fmi2DoStep
    do_step.argtypes, do_step.restype = [c_void_p, c_double, c_double, c_int], c_int
    free(component)
    free(component)  # second free: detected, ignored
    status = do_step(component, 0.0, 1e-3, 1)
    assert status == 3  # fmi2Error
    err = capfd.readouterr().err
    assert err.count("was freed (fmi2FreeInstance)") == 2 and "fmi2FreeInstance called" in err
    assert "fmi2DoStep called" in err


@pytest.mark.parametrize(
    "name,value",
    [
        ("platform_joint_angles_deg[1]", -1e30),
        ("platform_joint_angles_deg[2]", 400.0),
        ("base_side_m", 1e6),
        ("initial_phi_rad", 10.0),
    ],
)
def test_parameters_outside_their_bounds_are_refused(name, value):
    """Item 22: every parameter has min/max; a value outside is fmi2Error naming the parameter and range."""
    log = LogCapture()
    f, inst = _instance(logger=log)
    try:
        with pytest.raises(FMICallException):
            inst.setReal(f.vrs([name]), [value])
        assert name in log.text() and "outside [" in log.text()
    finally:
        inst.freeInstance()
    var = {v.name: v for v in f.description.modelVariables}[name]
    assert var.min is not None and var.max is not None and float(var.min) <= float(var.start) <= float(var.max)


@pytest.mark.parametrize("name", ["plant", TEST_VARIANT])
def test_a_restored_state_steps_exactly_as_the_original(name):
    """The Radau matrix kept from step to step (reused while Newton converges) and the Newton start
    are part of the FMU state: repeating steps from a saved state, raw or serialized, gives the same
    outputs to the last bit."""
    f, inst = _instance(name)
    inputs = TORQUES if name == "plant" else [f"theta_dot[{i}]" for i in (1, 2, 3)]
    outputs = POSE if name == "plant" else TORQUES
    levels = [[0.8, -0.4, 0.2], [1.0, -0.2, 0.1], [0.6, 0.0, -0.3], [0.9, -0.5, 0.4]]

    def steps(first: int) -> list[list[float]]:
        out = []
        for k, level in enumerate(levels, start=first):
            inst.setReal(f.vrs(inputs), level)
            inst.doStep(currentCommunicationPoint=k * 1e-4, communicationStepSize=1e-4)
            out.append(inst.getReal(f.vrs(outputs)))
        return out

    try:
        start(inst, 1.0)
        steps(0)
        saved = inst.getFMUstate()
        serialized = inst.serializeFMUstate(saved)
        first = steps(len(levels))
        inst.setFMUstate(saved)
        assert steps(len(levels)) == first
        inst.setFMUstate(inst.deSerializeFMUstate(serialized))
        assert steps(len(levels)) == first
        inst.freeFMUstate(saved)
    finally:
        inst.freeInstance()
