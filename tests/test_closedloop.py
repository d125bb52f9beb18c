"""The closed loop wired by port name: its chain-rule Jacobian against finite differences, and the
wiring against the parts evaluated by hand."""

import numpy as np
import pytest
from helpers import central_difference

from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.run.engine import prepare_variant


def _state(study, loop, t):
    ref = study.trajectory.build().evaluate([t])[0]
    y = np.zeros(loop.system.n_states)
    y[0:3] = ref[0] + np.array([2e-4, -1e-4, 1e-3])
    y[3:6] = [0.05, -0.03, 0.02]
    y[6:9] = ref[1]
    y[9:12] = [1.0, -0.5, 0.3]
    y[12:18] = 1e-4 * np.array([1.0, -1.0, 0.5, 1.0, 0.5, -0.5])  # inside sat()'s boundary layer
    return y


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["sp", "im"])
def test_closed_loop_jacobian_matches_finite_differences(variant):
    study = load_study("configs/paper.yaml")
    loop, _ = prepare_variant(study, study.controller(variant))
    t = 0.02
    y = _state(study, loop, t)
    exact = loop.jacobian(t, y)
    scale = 1e-4 * loop.system.typical_sizes
    fd = central_difference(lambda z: loop.derivative(t, y + scale * z), np.zeros(18), h=1.0) / scale
    np.testing.assert_allclose(exact, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


def test_wiring_feeds_the_plant_the_controllers_torque(plant):
    """xdot of the loop = plant rhs at the controller's tau (named ports, not positions)."""
    study = load_study("configs/paper.yaml")
    loop, _ = prepare_variant(study, study.controller("im"))
    y = _state(study, loop, 0.03)
    out = loop.outputs(0.03, y)
    np.testing.assert_allclose(
        loop.derivative(0.03, y)[:12], plant.derivative(y[:12], out["controller.tau"]), rtol=1e-12, atol=1e-12
    )
    theta, theta_dot = plant.motor(y[:12])
    np.testing.assert_allclose(out["plant.theta"], theta, rtol=1e-14)
    np.testing.assert_allclose(out["plant.theta_dot"], theta_dot, rtol=1e-12)
    assert loop.system.state_names[12] == "controller.observer_xf1[1]"
