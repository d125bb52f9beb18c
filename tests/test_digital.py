"""The controller on a board (study/control/digital.py): held torque, exactly discretized observer."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pm3rrr.study.control.board import observer_discretization
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.observer import discretized_observer, observer_derivative, observer_matrices, observer_poles
from pm3rrr.study.definitions.implementation import ImplementationSpec
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run import batch, columns, engine
from pm3rrr.study.systems.compiler import compile_system

needs_gcc = [
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]


def test_the_observer_matrices_are_eq_39_and_have_its_poles(rng):
    eps, eps1, h_p, h_v = 0.0123, 1e-3, 2.0, 1.5
    a, b = observer_matrices(eps, eps1, h_p, h_v)
    for _ in range(5):
        x1, x2, measured = rng.standard_normal(3)
        d1, d2 = observer_derivative(measured, x1, x2, eps, eps1, h_p, h_v)
        np.testing.assert_allclose(a @ [x1, x2] + b * measured, [d1, d2], rtol=1e-13)
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(a)), np.sort_complex(observer_poles(eps, eps1, h_p, h_v))
    )


@pytest.fixture(scope="module")
def paper():
    return load_study("configs/paper.yaml")


def _observer_parameters(spec, study):
    k_s = spec.controller_plant(study.plant).derived().link_stiffness_nm3
    eps = np.sqrt(spec.epsilon_sq_scale / k_s)
    g = spec.gains
    return eps, g.eps1, g.h_p, g.h_v


def test_the_zoh_discretization_is_the_held_input_solution_of_the_observer(paper):
    """One period of the continuous observer with the gauge value held equals Phi x + Gamma m."""
    spec = paper.controller("sp")
    period = 1e-4
    board = paper.model_copy(update={"implementation": ImplementationSpec(sample_rate_hz=1 / period)})
    phi, gamma, feed = observer_discretization(board, spec, period)
    eps, eps1, h_p, h_v = _observer_parameters(spec, paper)
    x0, measured = np.array([0.3, -2.0]), 0.7
    sol = solve_ivp(
        lambda t, x: observer_derivative(measured, x[0], x[1], eps, eps1, h_p, h_v),
        (0, period),
        x0,
        method="Radau",
        rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(phi @ x0 + gamma * measured, sol.y[:, -1], rtol=1e-8, atol=1e-9)
    np.testing.assert_array_equal(feed, 0.0)
    # stable for any period (Euler is not at 10 kHz: its factor 1 + T lambda is below -1)
    assert np.abs(np.linalg.eigvals(phi)).max() < 1
    lam = observer_poles(eps, eps1, h_p, h_v)
    assert np.abs(1 + period * lam).max() > 1
    # a structure without an observer keeps its estimate
    for got, want in zip(observer_discretization(board, paper.controller("bs"), period), (np.eye(2), 0, 0)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("method", ["euler", "tustin"])
def test_euler_and_tustin_advance_the_observer_as_their_rules_say(paper, method, rng):
    """Euler: x + T f(x, y_k); Tustin: x + T/2 (f(x_k, y_k) + f(x_k+1, y_k+1)), checked on the
    estimates X^_k = z_k + D y_k of a random gauge sequence; Euler's poles are 1 + T lambda."""
    eps, eps1, h_p, h_v = _observer_parameters(paper.controller("sp"), paper)
    a, b = observer_matrices(eps, eps1, h_p, h_v)
    period = 2e-5
    phi, gamma, feed = discretized_observer(a, b, period, method)
    y = rng.standard_normal(6)
    xhat, z = [np.array([0.2, -1.0])], np.array([0.2, -1.0]) - feed * y[0]
    for k in range(5):
        z = phi @ z + gamma * y[k]
        xhat.append(z + feed * y[k + 1])
    for k in range(5):
        f_k, f_next = a @ xhat[k] + b * y[k], a @ xhat[k + 1] + b * y[k + 1]
        step = period * f_k if method == "euler" else 0.5 * period * (f_k + f_next)
        np.testing.assert_allclose(xhat[k + 1], xhat[k] + step, rtol=1e-10, atol=1e-12)
    if method == "euler":
        np.testing.assert_allclose(
            np.sort_complex(np.linalg.eigvals(phi)), np.sort_complex(1 + period * np.linalg.eigvals(a))
        )
    else:  # the bilinear map of the continuous poles: inside the unit circle at every period
        assert np.abs(np.linalg.eigvals(discretized_observer(a, b, 1e-2, method)[0])).max() < 1


def _digital_run(study, name, rate_hz):
    spec = study.controller(name)
    loop = closed_loop_system(study, spec, 1.0 / rate_hz)
    compile_system(loop.system, loop.values, batch.check_state(loop))
    return engine.run_variant(study, spec, sample_period_s=1.0 / rate_hz)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, rates",
    # sp's high-gain loop needs faster sampling to be near its continuous self (at 5 kHz it is far off)
    [("bs", (5e3, 2e4, 8e4)), ("sp", (4e4, 1.6e5, 6.4e5))],
)
def test_the_torque_is_held_between_instants_and_the_run_converges_to_the_continuous_one(paper, name, rates):
    batch.compile_study(paper, [name])
    continuous = engine.run_variant(paper, paper.controller(name))
    tau = columns.leg_columns("tau", "nm")
    errors = []
    for rate in rates:
        run = _digital_run(paper, name, rate)
        assert run.status == "ok" and run.evaluation == "radau5/compiled"
        steps_per_instant = run.stats.steps / (paper.simulation.t_stop_s * rate)
        assert steps_per_instant < 1.2  # one step a period: the restarts cost nothing extra
        if rate == 5e3:  # 2 output samples a period: the odd ones repeat the last instant's torque
            values = run.timeseries[tau].to_numpy()
            np.testing.assert_array_equal(values[1::2], values[0:-1:2])
            assert np.abs(values[2::2] - values[0:-2:2]).max() > 0.1
        a = study_metrics(run.timeseries, paper)  # with the board's metrics, which the continuous run has not
        a = a[a.signal.isin(["tracking", "elastic"])]["value"].to_numpy()
        b = study_metrics(continuous.timeseries, paper)["value"].to_numpy()
        errors.append(np.abs(a - b).max() / np.abs(b).max())
    # a zero-order hold is first order: 4 times the rate, about 4 times closer
    assert errors[0] > 2.5 * errors[1] > 2.5**2 * errors[2]
    assert errors[-1] < 2e-3


pytestmark = needs_gcc
