"""FMU packaging: fmpy validation, modelDescription contents, self-contained sources."""

from __future__ import annotations

import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.model_description import read_build_description
from fmpy.validation import validate_fmu
from fmu_support import TEST_VARIANT, fmu, fmu_dir, study

from pm3rrr.fmu.cosim import start
from pm3rrr.study.model.parameters import vector_names

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]


def test_fmpy_validation_reports_no_problems():
    for name in ("plant", TEST_VARIANT):
        assert validate_fmu(str(fmu_dir() / f"{name}.fmu")) == [], name


def test_plant_model_description_is_complete():
    md = read_model_description(str(fmu_dir() / "plant.fmu"))
    assert md.modelExchange is not None and md.coSimulation is not None
    assert md.coSimulation.canInterpolateInputs and md.coSimulation.maxOutputDerivativeOrder == 1
    by_name = {v.name: v for v in md.modelVariables}
    values = study().plant.to_vector()
    for name, value in zip(vector_names(), values):
        var = by_name[name]
        assert (var.causality, var.variability) == ("parameter", "fixed")
        assert float(var.start) == value
    assert by_name["youngs_modulus_pa"].unit == "Pa" and by_name["base_side_m"].unit == "m"
    assert [v.name for v in md.modelVariables if v.causality == "input"] == ["tau[1]", "tau[2]", "tau[3]"]
    assert all(by_name[f"tau[{i}]"].unit == "N.m" for i in (1, 2, 3))
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    for prefix in ("theta", "theta_dot", "m"):
        assert {f"{prefix}[{i}]" for i in (1, 2, 3)} <= outputs
    for prefix in ("pose", "rigid_pose", "elastic"):
        assert {f"{prefix}_{a}" for a in ("x", "y", "phi")} <= outputs
    assert len(md.derivatives) == 12 and all(v.description for v in md.modelVariables)
    assert float(md.defaultExperiment.stopTime) == study().simulation.t_stop_s
    assert by_name["cs_max_substep_s"].variability == "tunable"


def test_controller_model_description_exposes_gains_and_trajectory():
    md = read_model_description(str(fmu_dir() / f"{TEST_VARIANT}.fmu"))
    by_name = {v.name: v for v in md.modelVariables}
    gains = study().controller(TEST_VARIANT).gains
    assert float(by_name["gain_c1"].start) == gains.c1 and by_name["gain_c1"].variability == "tunable"
    assert by_name["gain_c1"].unit == "1/s"
    assert float(by_name["trajectory_duration_s"].start) == study().trajectory.duration_s
    assert by_name["model_youngs_modulus_pa"].variability == "fixed"
    assert [v.name for v in md.modelVariables if v.causality == "input"] == [
        f"{p}[{i}]" for p in ("theta", "theta_dot", "m", "m_dot") for i in (1, 2, 3)
    ]
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    for prefix in ("tau", "tau0", "eps2_tau2", "tauf", "xf1_hat", "xf2_hat"):
        assert {f"{prefix}[{i}]" for i in (1, 2, 3)} <= outputs
    assert len(md.derivatives) == 6


def test_sources_rebuild_into_a_working_binary(tmp_path):
    """The sources and buildDescription inside the FMU suffice to compile it again."""
    path = fmu_dir() / "plant.fmu"
    with zipfile.ZipFile(path) as zf:
        zf.extractall(tmp_path)
        assert "binaries/linux64/plant.so" in zf.namelist()
        assert "sources/CMakeLists.txt" in zf.namelist()
    config = read_build_description(str(tmp_path))[0]
    sources = [str(tmp_path / "sources" / f) for f in config.sourceFileSets[0].sourceFiles]
    binary = tmp_path / "binaries" / "linux64" / "plant.so"
    binary.unlink()
    proc = subprocess.run(
        ["gcc", "-std=c99", "-O0", "-shared", "-fPIC", f"-I{tmp_path / 'sources'}", *sources, "-o", str(binary), "-lm"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rebuilt = fmu("plant")
    rebuilt.unzipdir = str(tmp_path)
    inst = rebuilt.instantiate("rebuilt")
    try:
        start(inst, 0.01)
        inst.setReal(rebuilt.vrs(["tau[1]"]), [5.0])
        inst.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        theta_dot = inst.getReal(rebuilt.vrs(["theta_dot[1]"]))[0]
    finally:
        inst.freeInstance()
    assert np.isfinite(theta_dot) and theta_dot > 0.0  # torque on motor 1 speeds it up


def test_generated_functions_share_the_core_and_small_parts_stand_alone():
    """init calls the core (no second copy of the control law); update (the rigid FK) is written on
    its own, not as a call of the whole core; ode_jac is the model's own Jacobian expression."""
    name = TEST_VARIANT
    with zipfile.ZipFile(fmu_dir() / f"{name}.fmu") as zf:
        files = {n.removeprefix("sources/"): zf.read(n).decode() for n in zf.namelist() if n.startswith("sources/")}
    core_lines = sum(text.count("\n") for f, text in files.items() if f.startswith(f"{name}_core"))
    assert f"pm3_{name}_core(a_, r_" in files[f"{name}_init.c"]
    assert files[f"{name}_init.c"].count("\n") < 0.1 * core_lines
    assert f"{name}_update.c" in files and files[f"{name}_update.c"].count("\n") < 0.5 * core_lines
    calls = files[f"{name}_calls.c"]
    assert f"int pm3_{name}_outputs(" in calls and f"int pm3_{name}_update(" not in calls
    assert f"{name}_ode_jac.c" in files and f"pm3_{name}_dirder(a, r" not in calls


def test_a_large_jacobian_expression_is_replaced_by_directional_derivatives():
    """The plant's own Jacobian expression is five times its core: its ode_jac is the loop over the
    directional derivative instead (no second copy of the derivative code)."""
    with zipfile.ZipFile(fmu_dir() / "plant.fmu") as zf:
        names = {n.removeprefix("sources/") for n in zf.namelist()}
        calls = zf.read("sources/plant_calls.c").decode()
    assert "plant_ode_jac.c" not in names and "pm3_plant_dirder(a, r" in calls
