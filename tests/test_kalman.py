"""The discrete Kalman observer: its gain solves the Riccati equation, the board's form of it is the
textbook filter exactly, its error covariance is the one it predicts, and the study refuses what
cannot mean anything."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from pm3rrr.study.control.board import board_parameter_values, observer_discretization
from pm3rrr.study.control.observer import (
    discrete_process_noise,
    fast_variable_model,
    kalman_gain,
    kalman_observer,
)
from pm3rrr.study.definitions.study import StudyError, parse_study

EPS, PERIOD, Q, R = 0.4827, 2.5e-4, 4.0e4, 2.95e-6


def test_the_process_noise_is_the_integral_of_the_white_noise_through_the_model():
    a, g = fast_variable_model(EPS)
    q_d = discrete_process_noise(a, g, Q, PERIOD)
    s = np.linspace(0.0, PERIOD, 4001)
    column = np.array([s / EPS, np.ones_like(s)])  # e^(A s) G in closed form
    reference = Q * np.trapezoid(column[:, None, :] * column[None, :, :], s)
    np.testing.assert_allclose(q_d, reference, rtol=1e-6)


def test_the_gain_solves_the_riccati_equation_and_gives_dlqe_s_predictor():
    import control as ct

    a_d, gain, p = kalman_gain(EPS, PERIOD, Q, R)
    a, g = fast_variable_model(EPS)
    q_d = discrete_process_noise(a, g, Q, PERIOD)
    c = np.array([[1.0, 0.0]])
    posterior = p - p @ c.T @ c @ p / (c @ p @ c.T + R)
    np.testing.assert_allclose(a_d @ posterior @ a_d.T + q_d, p, rtol=1e-9)  # the Riccati equation
    predictor, _, _ = ct.dlqe(a_d, np.eye(2), c, q_d, np.array([[R]]))
    np.testing.assert_allclose(a_d @ gain, predictor.ravel(), rtol=1e-12)
    with pytest.raises(ValueError, match="noisy measurement"):
        kalman_gain(EPS, PERIOD, Q, 0.0)


def test_the_board_form_is_the_textbook_filter_and_its_error_is_the_predicted_one():
    """X^_k = z_k + D y_k, z_k+1 = Phi z_k + Gamma y_k against x^ = x- + L (y - C x-), x-+ = A x^,
    on a simulated double integrator with the noises the filter assumes: equal to rounding, and the
    error's covariance over 40,000 samples the filter's posterior covariance within 5 %."""
    rng = np.random.default_rng(7)
    a_d, gain, p = kalman_gain(EPS, PERIOD, Q, R)
    phi, gamma, feed = kalman_observer(EPS, PERIOD, Q, R)
    a, g = fast_variable_model(EPS)
    noise = np.linalg.cholesky(discrete_process_noise(a, g, Q, PERIOD))
    n = 40_000
    x, prior, z = np.zeros(2), np.zeros(2), np.zeros(2)
    errors, gap = np.empty((n, 2)), 0.0
    for k in range(n):
        y = x[0] + np.sqrt(R) * rng.standard_normal()
        textbook = prior + gain * (y - prior[0])
        board = z + feed * y
        gap = max(gap, float(np.max(np.abs(board - textbook) / (1.0 + np.abs(textbook)))))
        errors[k] = textbook - x
        prior, z = a_d @ textbook, phi @ z + gamma * y
        x = a_d @ x + noise @ rng.standard_normal(2)
    assert gap < 1e-9
    c = np.array([[1.0, 0.0]])
    posterior = p - p @ c.T @ c @ p / (c @ p @ c.T + R)
    measured = np.cov(errors[1000:].T)
    np.testing.assert_allclose(np.diag(measured), np.diag(posterior), rtol=0.05)


def _digital(**controller):
    data = yaml.safe_load(open("configs/digital.yaml"))
    data["controllers"] = [{"name": "im_kalman", "kind": "im", "observer_discretization": "kalman", **controller}]
    data["comparisons"] = []
    return data


def test_the_board_designs_the_kalman_gain_for_its_gauges_noise_after_the_adc():
    study = parse_study(_digital(kalman_process_noise=1.0e5))
    spec = study.controller("im_kalman")
    board = study.implementation
    eps = float(np.sqrt(spec.epsilon_sq_scale / spec.controller_plant(study.plant).derived().link_stiffness_nm3))
    step = 2 * 0.8 / 2**24
    variance = (4.0e-4**2 + step**2 / 12) / eps**4
    expected = kalman_observer(eps, board.sample_period_s, 1.0e5, variance)
    for got, want in zip(observer_discretization(study, spec, board.sample_period_s), expected):
        np.testing.assert_allclose(got, want, rtol=1e-12)
    values = board_parameter_values(study, spec, board)
    assert np.all(np.isfinite(values))
    fast_study = parse_study(_digital(kalman_process_noise=1.0e7))
    faster = observer_discretization(fast_study, fast_study.controller("im_kalman"), board.sample_period_s)
    assert np.all(np.abs(faster[2]) > np.abs(expected[2]))  # more process noise: a larger gain


def test_the_study_refuses_a_kalman_observer_it_cannot_design(tmp_path):
    no_noise = _digital()
    no_noise["implementation"]["gauges"] = {}
    with pytest.raises(StudyError, match="observer_discretization: kalman designs its gain"):
        parse_study(no_noise)
    stray = _digital()
    stray["controllers"][0] = {"name": "im", "kind": "im", "kalman_process_noise": 1.0}
    with pytest.raises(StudyError, match="kalman_process_noise: is read only by"):
        parse_study(stray)
    continuous = _digital()
    del continuous["implementation"]
    with pytest.raises(StudyError, match="observer_discretization: applies to a controller on a board"):
        parse_study(continuous)
    bs = _digital()
    bs["controllers"] = [{"name": "bs", "kind": "bs", "kalman_process_noise": 1.0}]
    with pytest.raises(StudyError, match="kalman_process_noise does not apply to kind bs"):
        parse_study(bs)
