"""Plant FMU against the Python plant, open loop, in Co-Simulation and Model Exchange."""

from __future__ import annotations

import numpy as np
import pytest
from fmu_support import fmu, fmu_dir, study

from pm3rrr.fmu.check import TorqueProfile, open_loop_check, python_open_loop
from pm3rrr.fmu.cosim import open_loop_cs, open_loop_me

pytestmark = [pytest.mark.slow, pytest.mark.fmu, pytest.mark.gcc]

T_STOP_S = 0.02
TORQUE = TorqueProfile(hold_s=1e-3)


@pytest.fixture(scope="module")
def reference():
    return python_open_loop(study(), TORQUE, T_STOP_S, 1e-4)


def test_reference_motion_is_not_trivial(reference):
    _, poses = reference
    assert np.ptp(poses[:, 0]) > 5e-4 and np.ptp(poses[:, 2]) > 5e-3  # mm and mrad of motion to compare


@pytest.mark.parametrize("step_s", [1e-4, 5e-4, 1e-3])
def test_co_simulation_matches_python_plant(reference, step_s):
    t_ref, p_ref = reference
    t, poses = open_loop_cs(fmu("plant"), TORQUE, T_STOP_S, step_s)
    stride = int(round(step_s / 1e-4))
    p_ref_at = p_ref[::stride]
    np.testing.assert_allclose(t, t_ref[::stride], atol=1e-12)
    assert np.max(np.abs(poses[:, :2] - p_ref_at[:, :2])) < 1e-6
    assert np.max(np.abs(poses[:, 2] - p_ref_at[:, 2])) < 1e-5


def test_model_exchange_matches_python_plant(reference):
    t_ref, p_ref = reference
    t, poses = open_loop_me(fmu("plant"), TORQUE, T_STOP_S, TORQUE.hold_s, 1e-4)
    np.testing.assert_allclose(t, t_ref, atol=1e-12)
    assert np.max(np.abs(poses[:, :2] - p_ref[:, :2])) < 1e-6


def test_open_loop_check_table():
    table = open_loop_check(study(), fmu_dir() / "plant.fmu", t_stop=0.01)
    assert list(table["mode"]) == ["CoSimulation", "ModelExchange"]
    assert table["passed"].all()
    assert (table[["max_diff_x_m", "max_diff_y_m"]].to_numpy() < 1e-6).all()
