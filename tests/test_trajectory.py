import numpy as np
import pytest
from helpers import central_difference

from pm3rrr.study.model.trajectory import Trajectory, poly9_blend


def test_poly9_is_rest_to_rest():
    traj = Trajectory([0.1875, 0.108, 0.0], [0.03, 0.0, 0.0], 0.06)
    ends = traj.evaluate([0.0, 0.06])
    np.testing.assert_allclose(ends[0, 0], [0.1875, 0.108, 0.0])
    np.testing.assert_allclose(ends[1, 0], [0.2175, 0.108, 0.0], atol=1e-15)
    # derivatives 1..4 vanish at both ends (relative to their peak values)
    grid = traj.evaluate(np.linspace(0, 0.06, 601))
    for k in range(1, 5):
        peak = np.abs(grid[:, k, 0]).max()
        assert peak > 0
        assert np.abs(ends[:, k, 0]).max() < 1e-9 * peak
    assert float(poly9_blend(1.0)) == pytest.approx(1.0)  # 126, not the printed 125 (SPEC 9.1)
    assert float(poly9_blend(0.5)) == pytest.approx(0.5)


def test_derivatives_match_finite_differences():
    traj = Trajectory([0.1, 0.2, 0.0], [0.03, -0.01, 0.05], 0.06)
    for t in (0.007, 0.021, 0.043):
        d = traj.evaluate([t])[0]
        for k in range(4):
            fd = central_difference(lambda s, k=k: traj.evaluate(s)[0, k], np.array([t]), h=1e-6).ravel()
            np.testing.assert_allclose(d[k + 1], fd, rtol=1e-5, atol=1e-6 * np.abs(d[k + 1]).max())


def test_hold_is_constant_and_outside_the_move_the_blend_is_flat():
    hold = Trajectory([0.2, 0.1, 0.01], [0, 0, 0], 0.06).evaluate([0.0, 0.05, 0.2])
    np.testing.assert_allclose(hold[:, 0], [[0.2, 0.1, 0.01]] * 3)
    assert np.all(hold[:, 1:] == 0)
    after = Trajectory([0, 0, 0], [1, 1, 1], 0.06).evaluate([0.08])
    np.testing.assert_allclose(after[0, 0], 1.0)
    assert np.all(after[0, 1:] == 0)
