"""The closed loop's exact Jacobian (handed to the stiff solver) against finite differences."""
import numpy as np
import pytest

from pm3rrr.study.closedloop import TYPICAL_SIZE, ClosedLoop
from pm3rrr.study.controller import build_controller
from pm3rrr.study.spec import load_study

from helpers import central_difference


@pytest.mark.parametrize("variant", ["sp", "im"])
def test_closed_loop_jacobian_matches_finite_differences(variant, plant):
    study = load_study("configs/paper.yaml")
    loop = ClosedLoop(plant, build_controller(study, study.controller(variant)))
    t = 0.02
    ref = study.trajectory.build().evaluate([t])[0]
    y = loop.initial_state(ref[0] + np.array([2e-4, -1e-4, 1e-3]))
    y[3:6] = [0.05, -0.03, 0.02]
    y[6:9] = ref[1]
    y[9:12] = [1.0, -0.5, 0.3]
    y[12:18] = 1e-4 * np.array([1.0, -1.0, 0.5, 1.0, 0.5, -0.5])  # inside sat()'s boundary layer
    exact = loop.jacobian(t, y)
    scale = 1e-4 * TYPICAL_SIZE
    fd = central_difference(lambda z: loop.derivative(t, y + scale * z), np.zeros(18), h=1.0) / scale
    np.testing.assert_allclose(exact, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())
