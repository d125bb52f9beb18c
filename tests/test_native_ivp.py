"""The compiled adaptive Radau IIA (study/systems/c/ivp.c) against scipy's Radau and exact solutions.

Small systems are written as CasADi SX functions with the engine's signature (t, x, u, p, d) ->
(xdot, y), compiled with the library builder the cache uses, and integrated in C.
"""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pm3rrr.study.systems.compiler import build_library
from pm3rrr.study.systems.native import CompiledFunction, integrate_compiled
from pm3rrr.study.systems.solver import SolverFailure, SolverLimits, integrate

pytestmark = [
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]


def _system(name, xdot, x, p, d=None, update=None, tmp_path=None):
    """Compile (t, x, u, p, d) -> (xdot, y=x) and, with memory, (t, x, u, p, d) -> d_next."""
    t, u = ca.SX.sym("t"), ca.SX.sym("u", 0)
    d = ca.SX.sym("d", 0) if d is None else d
    fn = ca.Function(f"{name}_dyn", [t, x, u, p, d], [xdot(t, x, p, d), x])
    build_library(fn, tmp_path, f"{name}_dyn", units=1)
    dyn = CompiledFunction(tmp_path / f"{name}_dyn.so", fn.name())
    upd = None
    if update is not None:
        g = ca.Function(f"{name}_upd", [t, x, u, p, d], [update(t, x, p, d)])
        build_library(g, tmp_path, f"{name}_upd", units=1)
        upd = CompiledFunction(tmp_path / f"{name}_upd.so", g.name())
    numeric = ca.Function(f"{name}_num", [t, x, p, d], [xdot(t, x, p, d)])
    return dyn, upd, numeric


@pytest.fixture(scope="module")
def van_der_pol(tmp_path_factory):
    """Van der Pol with mu = 100 (stiff relaxation oscillations)."""
    x, p = ca.SX.sym("x", 2), ca.SX.sym("mu")
    dyn, _, numeric = _system(
        "vdp",
        lambda t, x, p, d: ca.vertcat(x[1], p * ((1 - x[0] ** 2) * x[1]) - x[0]),
        x,
        p,
        tmp_path=tmp_path_factory.mktemp("vdp"),
    )
    return dyn, numeric


def _scipy(numeric, params, x0, t_stop, t_eval, rtol, atol):
    """scipy's Radau (the engine's reference method) with the exact Jacobian."""
    t, x = ca.SX.sym("t"), ca.SX.sym("x", len(x0))
    xdot = numeric(t, x, params, ca.SX(0, 1))
    f = ca.Function("f", [t, x], [xdot])
    j = ca.Function("j", [t, x], [ca.jacobian(xdot, x)])
    return integrate(
        lambda t, y: np.asarray(f(t, y)).ravel(),
        lambda t, y: np.asarray(j(t, y)),
        x0,
        t_stop,
        t_eval=t_eval,
        rtol=rtol,
        atol=atol,
    )


@pytest.mark.slow
def test_stiff_van_der_pol_matches_a_tight_reference_and_takes_scipys_steps(van_der_pol):
    dyn, numeric = van_der_pol
    mu, x0, t_stop, t_eval = 100.0, np.array([2.0, 0.0]), 300.0, np.linspace(0, 300.0, 301)
    rtol, atol = 1e-6, np.array([1e-6, 1e-6])
    got = integrate_compiled(
        dyn, x0, t_stop, params=np.array([mu]), t_eval=t_eval, rtol=rtol, atol=atol, nominal=np.ones(2)
    )
    ref = _scipy(numeric, mu, x0, t_stop, t_eval, 1e-10, 1e-10)
    assert got.stats.success and got.stats.method == "radau5"
    # the relaxation oscillation's position: within tolerance-sized errors where it is smooth
    err = np.abs(got.x[:, 0] - ref.x[:, 0])
    assert np.median(err) < 1e-4 and err.max() < 5e-2  # the fast jumps move a sample's value a lot
    scipy_run = _scipy(numeric, mu, x0, t_stop, t_eval, rtol, atol)
    assert abs(got.stats.steps - scipy_run.stats.steps) <= 0.1 * scipy_run.stats.steps


def test_error_follows_the_tolerance(van_der_pol):
    """Tighter rtol, smaller error: a solver that ignored its tolerance would not do this."""
    dyn, numeric = van_der_pol
    x0, t_stop = np.array([2.0, 0.0]), 1.0
    ref = solve_ivp(
        lambda t, y: np.asarray(numeric(t, y, 5.0, [])).ravel(),
        (0, t_stop),
        x0,
        method="Radau",
        rtol=1e-13,
        atol=1e-13,
        t_eval=[t_stop],
    )
    errors = []
    for rtol in (1e-4, 1e-6, 1e-8):
        got = integrate_compiled(
            dyn,
            x0,
            t_stop,
            params=np.array([5.0]),
            t_eval=np.array([0.0, t_stop]),
            rtol=rtol,
            atol=rtol,
            nominal=np.ones(2),
        )
        errors.append(np.abs(got.x[-1] - ref.y[:, 0]).max())
    assert errors[0] > 10 * errors[1] > 100 * errors[2]
    assert errors[1] < 1e-4


def test_dense_output_and_the_grid(tmp_path):
    """x' = -x + sin(t): the exact solution at 101 output times, between and on the steps."""
    x, p = ca.SX.sym("x", 1), ca.SX.sym("p", 0)
    dyn, _, _ = _system("lin", lambda t, x, p, d: -x + ca.sin(t), x, p, tmp_path=tmp_path)
    t_eval = np.linspace(0.0, 5.0, 101)
    got = integrate_compiled(
        dyn, np.array([1.0]), 5.0, params=np.zeros(0), t_eval=t_eval, rtol=1e-9, atol=1e-12, nominal=np.ones(1)
    )
    exact = 1.5 * np.exp(-t_eval) + 0.5 * (np.sin(t_eval) - np.cos(t_eval))
    assert np.abs(got.x[:, 0] - exact).max() < 1e-8
    assert got.t is t_eval or np.array_equal(got.t, t_eval)


def _zoh_run(tmp_path, a, gain, period, t_stop, t_eval, atol):
    """x' = -a x + d from x = 1, with d <- -K x at each sample instant (a held control), in C."""
    x, p, d = ca.SX.sym("x", 1), ca.SX.sym("p", 2), ca.SX.sym("d", 1)
    dyn, upd, _ = _system(
        "zoh",
        lambda t, x, p, d: -p[0] * x + d,
        x,
        p,
        d=d,
        update=lambda t, x, p, d: -p[1] * x,
        tmp_path=tmp_path,
    )
    return integrate_compiled(
        dyn,
        np.array([1.0]),
        t_stop,
        params=np.array([a, gain]),
        t_eval=t_eval,
        rtol=1e-10,
        atol=atol,
        nominal=np.ones(1),
        update=upd,
        d0=np.zeros(1),
        sample_period_s=period,
    )


def test_sample_instants_reproduce_the_exact_discrete_recurrence(tmp_path):
    """Between instants the held d makes x' = -a x + d linear: x_{k+1} = e^{-aT} x_k + (1 - e^{-aT}) d_k / a."""
    a, gain, period, t_stop = 30.0, 50.0, 1e-2, 0.5
    instants = np.arange(0, 51) * period
    got = _zoh_run(tmp_path, a, gain, period, t_stop, instants, atol=1e-12)
    xk, expected_x, expected_d = 1.0, [], []
    phi = np.exp(-a * period)
    for _ in instants:
        dk = -gain * xk
        expected_x.append(xk)
        expected_d.append(dk)  # the rows at an instant hold the memory after its update
        xk = phi * xk + (1 - phi) * dk / a
    assert np.abs(got.x[:, 0] - expected_x).max() < 1e-9
    assert np.abs(got.d[:, 0] - expected_d).max() < 1e-7
    assert got.updates == len(instants)
    # the continuous loop (d = -K x always) is different: the held control is what is integrated
    assert np.abs(got.x[:, 0] - np.exp(-(a + gain) * instants)).max() > 1e-2


def test_one_held_interval_equals_the_continuous_solution_under_that_constant_input(tmp_path):
    a, gain, period = 30.0, 50.0, 0.04
    t_eval = np.linspace(0, period, 41)
    got = _zoh_run(tmp_path, a, gain, period, period, t_eval, atol=1e-13)
    held = -gain * 1.0
    exact = np.exp(-a * t_eval) + held / a * (1 - np.exp(-a * t_eval))
    assert np.abs(got.x[:-1, 0] - exact[:-1]).max() < 1e-9


def test_limits_and_non_finite_values_fail_the_run_with_reasons(van_der_pol, tmp_path):
    dyn, _ = van_der_pol
    with pytest.raises(SolverFailure, match="max_steps = 20") as info:
        integrate_compiled(
            dyn,
            np.array([2.0, 0.0]),
            2000.0,
            params=np.array([1000.0]),
            t_eval=np.array([0.0]),
            rtol=1e-6,
            atol=1e-6,
            nominal=np.ones(2),
            limits=SolverLimits(max_steps=20),
        )
    assert info.value.stats.steps == 20 and not info.value.stats.success
    x, p = ca.SX.sym("x", 1), ca.SX.sym("p", 0)
    blow, _, _ = _system("blow", lambda t, x, p, d: x**2, x, p, tmp_path=tmp_path)  # x = 1/(1 - t): inf at t = 1
    with pytest.raises(SolverFailure) as info:
        integrate_compiled(
            blow,
            np.array([1.0]),
            2.0,
            params=np.zeros(0),
            t_eval=np.array([0.0, 2.0]),
            rtol=1e-6,
            atol=1e-9,
            nominal=np.ones(1),
            state_names=("x",),
        )
    assert 0.9 < info.value.t_fail_s < 1.01 and info.value.diverged == ["x"]


def test_bad_problems_are_refused_before_integrating(van_der_pol):
    dyn, _ = van_der_pol
    with pytest.raises(ValueError, match="t_eval"):
        integrate_compiled(
            dyn,
            np.array([2.0, 0.0]),
            1.0,
            params=np.array([1.0]),
            t_eval=np.array([0.5, 0.2]),
            rtol=1e-6,
            atol=1e-6,
            nominal=np.ones(2),
        )
    with pytest.raises(ValueError, match="memory"):
        integrate_compiled(
            dyn,
            np.array([2.0, 0.0]),
            1.0,
            params=np.array([1.0]),
            t_eval=np.array([0.0]),
            rtol=1e-6,
            atol=1e-6,
            nominal=np.ones(2),
            d0=np.zeros(1),
        )
