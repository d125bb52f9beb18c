"""The FMUs in importers the project does not drive itself, and what such importers rely on: start
anywhere, true ModelStructure dependencies, exact directional derivatives, units, bounds, docs; the
closed-loop FMUs against the monolithic engine (bs and sp on the short study; im in `fmu check`)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile
from ctypes import c_double

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from fmu_support import SMALL_VARIANTS, LogCapture, monolithic_short, short_study, small_fmu, small_fmu_dir

from pm3rrr.fmu import comparison, importers, libcosim
from pm3rrr.fmu.study_fmus import home_sensor_values
from pm3rrr.study.control.controller import controller_system
from pm3rrr.study.model.plant import PlantModel

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]

SMALL_FMUS = ["plant", *SMALL_VARIANTS, *(f"closedloop_{v}" for v in SMALL_VARIANTS)]


@pytest.mark.parametrize("name", SMALL_FMUS)
def test_fmpy_validation_and_default_simulation(name):
    """fmpy.simulate_fmu with no options starts and reaches the stop time, for every kind of FMU."""
    path = small_fmu_dir() / f"{name}.fmu"
    assert validate_fmu(str(path)) == []
    row = importers.default_simulation(path)
    assert row["error"] == "" and row["started"] and row["finished"], row


# --- start anywhere ----------------------------------------------------------------------------


def test_controller_input_start_values_are_the_home_pose_sensors():
    md = read_model_description(str(small_fmu_dir() / "sp.fmu"))
    start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "input"}
    np.testing.assert_allclose([start[f"theta[{i}]"] for i in (1, 2, 3)], home_sensor_values(short_study()), rtol=1e-12)
    assert all(start[f"{p}[{i}]"] == 0.0 for p in ("theta_dot", "m") for i in (1, 2, 3))
    assert np.all(np.abs(home_sensor_values(short_study())) > 0.1)  # not the unreachable 0 rad of before


def test_outputs_read_before_inputs_are_set_then_the_state_follows_the_inputs():
    """libcosim's order: outputs read during initialisation (start values), then inputs set; the
    observer starts from the inputs set by fmi2ExitInitializationMode."""
    f = small_fmu("sp")
    inst = f.instantiate("early_read")
    theta = home_sensor_values(short_study())
    m = np.array([0.02, -0.01, 0.015])
    try:
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        early = inst.getReal(f.vrs(["tau[1]", "tau[2]", "tau[3]", "observer_xf1[1]"]))
        assert np.all(np.isfinite(early))
        inst.setReal(f.vrs([f"m[{i}]" for i in (1, 2, 3)]), list(m))
        inst.exitInitializationMode()
        xhat = inst.getReal(
            f.vrs([f"observer_xf1[{i}]" for i in (1, 2, 3)] + [f"observer_xf2[{i}]" for i in (1, 2, 3)])
        )
    finally:
        inst.freeInstance()
    study = short_study()
    expected, _ = controller_system(study, study.controller("sp")).initial_state(
        theta=theta, m=m, eta_guess=study.trajectory.start
    )
    np.testing.assert_allclose(xhat, expected, rtol=1e-9, atol=1e-9)
    assert abs(xhat[0] - early[3]) > 1e-3 * abs(expected[0])  # the early read did not fix the state


def test_unreachable_input_pose_is_an_error_naming_the_inputs():
    log = LogCapture()
    f = small_fmu("sp")
    inst = f.instantiate("unreachable", logger=log)
    try:
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        inst.setReal(f.vrs(["theta[1]", "theta[2]", "theta[3]"]), [0.0, 0.0, 0.0])
        with pytest.raises(FMICallException):
            inst.exitInitializationMode()
    finally:
        inst.freeInstance()
    text = log.text()
    assert "theta[1] = 0" in text and "theta[3] = 0" in text and "reachable" in text
    assert "check the parameters)" not in text  # the old message blamed the parameters


# --- ModelStructure and directional derivatives --------------------------------------------------


def _structure(name):
    path = small_fmu_dir() / f"{name}.fmu"
    with zipfile.ZipFile(path) as zf:
        root = ET.fromstring(zf.read("modelDescription.xml"))
    variables = root.find("ModelVariables").findall("ScalarVariable")
    names = {k + 1: v.get("name") for k, v in enumerate(variables)}
    deps = {}
    for block in ("Outputs", "Derivatives", "InitialUnknowns"):
        for u in root.find("ModelStructure").find(block).findall("Unknown"):
            deps[(block, names[int(u.get("index"))])] = {names[int(i)] for i in u.get("dependencies").split()}
    return root, variables, deps


def test_dependencies_are_those_of_the_code():
    _, _, plant = _structure("plant")
    # the plant's outputs are functions of its states only: no direct feed-through, no algebraic loop
    assert all(not any(d.startswith("tau[") for d in deps) for (b, _), deps in plant.items() if b == "Outputs")
    assert plant[("Outputs", "m[2]")] == {"m2_per_m"}
    assert {"tau[1]", "tau[2]", "tau[3]"} <= plant[("Derivatives", "der(xdot_m_s)")]
    assert "initial_x_m" in plant[("InitialUnknowns", "pose_x")]
    _, _, sp = _structure("sp")
    assert {"theta[1]", "theta_dot[3]"} <= sp[("Outputs", "tau[1]")]
    assert sp[("Outputs", "eps2_tau2[1]")] == set()  # sp applies no eps^2 tau2
    assert sp[("Outputs", "reference_x")] == set()  # a function of time only
    assert "m_dot[1]" not in sp[("Outputs", "tau[1]")]  # the observer's estimate, not the true rate
    assert "m_dot[1]" in sp[("Outputs", "xf2_true[1]")]
    _, _, loop = _structure("closedloop_sp")
    # the disturbance reaches the outputs only through the applied torque (the states carry the rest)
    fed = {
        name
        for (b, name), deps in loop.items()
        if b == "Outputs" and any(d.startswith("actuator.disturbance") for d in deps)
    }
    assert fed == {f"actuator.tau[{i}]" for i in (1, 2, 3)}
    assert loop[("Outputs", "actuator.tau[2]")] >= {"actuator.disturbance[2]"}


@pytest.mark.parametrize("name", ["plant", "sp", "closedloop_bs"])
def test_directional_derivatives_match_finite_differences_and_the_dependencies(name):
    """fmi2GetDirectionalDerivative (Model Exchange) against central differences of the outputs and
    derivatives; every nonzero derivative is a listed dependency."""
    f = small_fmu(name)
    _, _, deps = _structure(name)
    md = f.description
    assert md.modelExchange.providesDirectionalDerivative and md.coSimulation.providesDirectionalDerivative
    states = [d.variable.derivative.name for d in md.derivatives]
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    names = outputs + [f"der({s})" for s in states]
    unknowns = f.vrs(names)
    inst = f.instantiate(f"dd_{name}", kind="ModelExchange")
    n_x = len(states)
    buf = (c_double * n_x)()
    rng = np.random.default_rng(11)
    try:
        inst.setupExperiment(startTime=0.0)
        inst.enterInitializationMode()
        inst.exitInitializationMode()
        inst.newDiscreteStates()
        inst.enterContinuousTimeMode()
        inst.getContinuousStates(buf, n_x)
        nominal = np.array([float(v.nominal or 1.0) for v in md.modelVariables if v.name in states])
        x0 = np.array(buf[:]) + 0.01 * nominal * rng.normal(size=n_x)  # off the rest state
        u0 = np.array(inst.getReal(f.vrs(inputs))) + (rng.normal(0.0, 0.5, len(inputs)) if name == "plant" else 0.0)

        def evaluate(x, u):
            buf[:] = list(x)
            inst.setContinuousStates(buf, n_x)
            if inputs:
                inst.setReal(f.vrs(inputs), list(u))
            return np.array(inst.getReal(unknowns))

        exact = _engine_jacobian(name, u0)
        checked = 0
        for known in states[:5] + inputs[:2]:
            evaluate(x0, u0)
            dd = np.array(inst.getDirectionalDerivative(unknowns, f.vrs([known]), [1.0]))
            if known in states:
                k = states.index(known)
                h = 1e-5 * nominal[k]
                step = np.zeros(n_x)
                step[k] = h
                fd = (evaluate(x0 + step, u0) - evaluate(x0 - step, u0)) / (2 * h)
            else:
                k, h = inputs.index(known), 1e-5
                step = np.zeros(len(inputs))
                step[k] = h
                fd = (evaluate(x0, u0 + step) - evaluate(x0, u0 - step)) / (2 * h)
            # finite differences are good to ~1e-3 of the column's largest entry (the stiff plant spans 1e8)
            scale = np.maximum(np.abs(fd), 1e-3 * max(1e-6, np.max(np.abs(fd))))
            bad = np.abs(dd - fd) > 2e-3 * scale
            if known in states and exact is not None:  # the stiff derivatives: checked exactly below
                bad[len(outputs) :] = False
            assert not bad.any(), (known, [(names[j], dd[j], fd[j]) for j in np.flatnonzero(bad)])
            if known in states and exact is not None:  # the engine's exact Jacobian column, to rounding
                column = exact(x0)[:, states.index(known)]
                np.testing.assert_allclose(dd[len(outputs) :], column, rtol=1e-9, atol=1e-12 * np.max(np.abs(column)))
            for j, value in enumerate(dd):  # a nonzero derivative means a listed dependency
                block = "Outputs" if j < len(outputs) else "Derivatives"
                if abs(value) > 1e-12:
                    assert known in deps[(block, names[j])], (names[j], known)
            checked += 1
        assert checked == min(5, n_x) + min(2, len(inputs))
    finally:
        inst.freeInstance()


def _engine_jacobian(name, u0):
    """d xdot / d x of the Python engine at t = 0 (plant: at the torque u0; closed loop: no disturbance)."""
    study = short_study()
    plant = PlantModel(study.plant, condition_limit=study.condition_limit)
    if name == "plant":
        return lambda x: plant.jacobian(x, u0)
    if name.startswith("closedloop_"):
        from pm3rrr.study.run.engine import prepare_variant

        loop, _ = prepare_variant(study, study.controller(name.split("_", 1)[1]))
        return lambda y: loop.jacobian(0.0, y)
    return None


# --- metadata ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["plant", "sp", "closedloop_sp"])
def test_every_variable_has_a_defined_unit_and_every_parameter_finite_bounds(name):
    root, variables, _ = _structure(name)
    defined = {u.get("name") for u in root.find("UnitDefinitions").findall("Unit")}
    assert "1" in defined
    for v in variables:
        real = v.find("Real")
        assert real.get("unit") in defined, v.get("name")
        assert v.get("description"), v.get("name")
        if v.get("causality") == "parameter":
            lo, hi = float(real.get("min")), float(real.get("max"))
            assert np.isfinite(lo) and np.isfinite(hi) and lo <= float(real.get("start")) <= hi, v.get("name")
    if name == "sp":
        by_name = {v.get("name"): v.find("Real") for v in variables}
        assert by_name["gain_k_f"].get("unit") == "1" and by_name["xf1_hat[1]"].get("unit") == "N.m2"
    with zipfile.ZipFile(small_fmu_dir() / f"{name}.fmu") as zf:
        doc = zf.read("documentation/index.html").decode()
    assert "How to couple it" in doc and "communication step" in doc and "N.m" in doc


# --- closed-loop FMUs and libcosim against the engine ---------------------------------------------


@pytest.mark.parametrize("variant", SMALL_VARIANTS)
def test_closed_loop_fmu_matches_the_engine_in_fmpy_and_libcosim(variant):
    """At a 1e-3 s communication step, metrics within 0.5 % of the monolithic run (same samples)."""
    rows = importers.closed_loop_rows(
        short_study(), small_fmu_dir() / f"closedloop_{variant}.fmu", variant, monolithic_short(variant)
    )
    assert [r["importer"] for r in rows] == ["fmpy CS", "fmpy ME", "libcosim"]
    for row in rows:
        assert row["status"] == "ok", row
        assert row["max_metric_diff_pct"] < importers.CLOSEDLOOP_TOLERANCE_PCT, row
        assert abs(row["t_end_s"] - short_study().simulation.t_stop_s) < 1e-9
    assert rows[0]["max_metric_diff_pct"] < 0.01  # CS sub-steps: as accurate as the engine


def test_closed_loop_disturbance_input_moves_the_platform():
    from fmpy import simulate_fmu

    path = str(small_fmu_dir() / "closedloop_sp.fmu")
    plain = simulate_fmu(path, output=["plant.pose_x", "tracking.error_y"])
    pushed = simulate_fmu(
        path, output=["plant.pose_x", "tracking.error_y"], start_values={"actuator.disturbance[2]": 5.0}
    )
    assert np.max(np.abs(pushed["tracking.error_y"] - plain["tracking.error_y"])) > 1e-5


def test_libcosim_plant_and_controller_follow_the_engine():
    """libcosim (Jacobi zero-order hold) at 1e-5 s: plant + sp start and run to the end near the engine."""
    ts = libcosim.plant_controller(
        small_fmu_dir() / "plant.fmu", small_fmu_dir() / "sp.fmu", "sp", 1e-5, short_study().simulation.t_stop_s
    )
    assert len(ts) == 6000 and abs(ts["t_s"].iloc[-1] - 0.06) < 1e-12
    cmp = comparison.metric_comparison(ts, monolithic_short("sp"), short_study())
    assert cmp["max_metric_diff_pct"] < importers.LIBCOSIM_TOLERANCE_PCT, cmp
