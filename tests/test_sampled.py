"""The sampled-data loop's exact linearization (study/run/sampled.py, study/systems/discrete.py)
against second methods: the flow of the linearized loop integrated with its time-varying Jacobian,
the continuous loop's poles as the period goes to zero, and the nonlinear board simulation's
growth and decay."""

from __future__ import annotations

import math
import shutil

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pm3rrr.study.control.board import DRIVE_LAG
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.definitions.implementation import ImplementationSpec
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.run import batch, engine
from pm3rrr.study.run.linear import held_study, linearize_at_rest, pose_of
from pm3rrr.study.run.sampled import SampledLoop, scan_rates
from pm3rrr.study.systems.compiler import compile_system
from pm3rrr.study.systems.discrete import equivalent_poles, sampled_jacobians
from pm3rrr.study.systems.native import integrate_compiled
from pm3rrr.study.systems.system import system_symbols


@pytest.fixture(scope="module")
def digital():
    return load_study("configs/digital.yaml")


@pytest.fixture(scope="module")
def paper():
    return load_study("configs/paper.yaml")


def ideal_board(study, rate_hz: float):
    """``study`` on a board with ideal sensors, no delay and the observer by zoh (closed_loop_system's
    ``sample_period_s`` board) at ``rate_hz``."""
    return study.model_copy(update={"implementation": ImplementationSpec(sample_rate_hz=rate_hz)})


def test_the_interval_map_is_the_linearized_loop_integrated_under_the_held_memory(digital):
    """One period of the loop on configs/digital.yaml's board (anti-alias filters, a 1 kHz current
    loop): the block exponential's map equals scipy's integration of dx' = A x + F(t) d with F(t)
    the loop's own Jacobian d xdot / d d at each time since the instant (the drives' torque moving
    by its closed-form lag), the memory held; and the drives' torque it carries to the next instant
    is the board's torque output there."""
    loop = SampledLoop.at_rest(digital, digital.controller("im"))
    rate = 4000.0
    values = loop.values_at(rate)
    x0, d0 = loop.equilibrium(values)
    lin = loop.discretized(rate)
    system = loop.system
    n_x, n_d = system.n_states, system.n_memory
    rng = np.random.default_rng(3)
    dx = 1e-3 * rng.standard_normal(n_x) * system.typical_sizes
    dd = 1e-3 * rng.standard_normal(n_d)
    t, x, u, p, d = system_symbols(system, ca.MX)
    dyn = system.functions["dynamics"]
    xdot, y = dyn.call([t, x, u, p, d], True, False)
    f_fn = ca.Function("f", [t, x, u, p, d], [ca.jacobian(xdot, d)])
    torque = y[system.output_slice(f"controller.{DRIVE_LAG.output}")]
    g_fn = ca.Function("g", [t, x, u, p, d], [ca.jacobian(torque, d)])
    zeros = np.zeros(system.n_inputs)
    a = np.asarray(sampled_jacobians(system)(0.0, x0, zeros, values, d0)[0], float)
    period = 1.0 / rate

    def rhs(s, state):
        return a @ state + np.asarray(f_fn(s, x0, zeros, values, d0), float) @ dd

    sol = solve_ivp(rhs, (0.0, period), dx, method="DOP853", rtol=1e-11, atol=1e-14)
    mapped = lin.flow[: n_x + n_d, : n_x + n_d] @ np.concatenate([dx, dd])
    np.testing.assert_allclose(mapped[:n_x], sol.y[:, -1], rtol=1e-7, atol=1e-9 * np.abs(sol.y[:, -1]).max())
    drive = [k for k, s in enumerate(system.memory) if s.name.startswith("controller.drive_torque[")]
    reached = np.asarray(g_fn(period, x0, zeros, values, d0), float) @ dd
    np.testing.assert_allclose(mapped[n_x + np.array(drive)], reached, rtol=1e-9, atol=1e-12)


def test_the_equivalent_poles_converge_to_the_continuous_loop_s_as_the_period_goes_to_zero(paper):
    """im on an ideal board at 100, 200, 400 and 800 kHz: each continuous pole of the loop has an
    equivalent pole ln(z) / T that approaches it; the plant's poles at first order in T (the held
    torque's half-period lag), the fitted order within 0.8 ... 1.2."""
    spec = paper.controller("im")
    continuous = linearize_at_rest(paper, spec).poles
    loop = SampledLoop.at_rest(ideal_board(paper, 1e5), spec)
    rates = [1e5, 2e5, 4e5, 8e5]
    errors = []
    for rate in rates:
        s = equivalent_poles(loop.discretized(rate).eigenvalues, 1.0 / rate)
        assert s.size == continuous.size  # the same states: the plant and the observer
        errors.append([np.min(np.abs(s - lam)) / abs(lam) for lam in continuous])
    errors = np.array(errors)  # (rates, poles)
    plant = np.abs(continuous) < 5e3  # the observer's pair is near -4e4 1/s
    order = -np.polyfit(np.log(rates), np.log(errors[:, plant].max(axis=1)), 1)[0]
    assert 0.8 < order < 1.2, errors[:, plant].max(axis=1)
    assert errors[-1, plant].max() < 5e-3  # 0.2 % at 800 kHz
    assert np.all(errors[-1, ~plant] < errors[0, ~plant])


def test_a_scan_finds_every_crossing_of_a_stability_that_is_not_monotone():
    """A made-up radius, unstable below 50 Hz, between 200 and 300 Hz: both intervals bisected."""
    radius = lambda r: 1.2 if r < 50 or 200 <= r < 300 else 0.5  # noqa: E731
    scan = scan_rates(radius, np.logspace(1, 4, 25), rel_tol=1e-6)
    np.testing.assert_allclose(scan.crossings_hz, [50, 200, 300], rtol=1e-5)
    assert scan.lowest_stable_hz == pytest.approx(300, rel=1e-5)
    assert len(scan.stable_intervals) == 2


def _board_run_from(study, spec, rate_hz: float, x0, t_stop: float):
    """The nonlinear loop on the ideal board from plant state ``x0`` (the board starting by its
    rule), compiled: (instants, states)."""
    loop = closed_loop_system(study, spec, 1.0 / rate_hz)
    compile_system(loop.system, loop.values, batch.check_state(loop))
    evaluator, _ = engine.prepare_variant(study, spec, sample_period_s=1.0 / rate_hz)
    _, d0 = evaluator.initial_state_and_memory()
    times = np.arange(int(t_stop * rate_hz) + 1) / rate_hz
    sol = integrate_compiled(
        evaluator.native["dynamics"],
        x0,
        times[-1],
        params=evaluator.params,
        t_eval=times,
        rtol=1e-9,
        atol=1e-15 * evaluator.system.typical_sizes,
        nominal=evaluator.system.typical_sizes,
        n_inputs=evaluator.system.n_inputs,
        update=evaluator.native["update"],
        d0=d0,
        sample_period_s=1.0 / rate_hz,
    )
    return sol.t, sol.x


def _envelope_rate(t, signal, window_s: float, start_s: float) -> float:
    """Slope [1/s] of log(max |signal|) over windows of ``window_s`` from ``start_s`` on."""
    edges = np.arange(start_s, t[-1] - window_s / 2, window_s)
    peaks = [np.abs(signal[(t >= a) & (t < a + window_s)]).max() for a in edges]
    return float(np.polyfit(edges, np.log(peaks), 1)[0])


@pytest.mark.slow
@pytest.mark.gcc
@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)")
def test_the_nonlinear_loop_grows_where_the_eigenvalues_say_and_at_their_rate(paper):
    """im with the observer by zoh on an ideal board: at 5 kHz the map has an eigenvalue outside the
    unit circle and the nonlinear board simulation, started slightly off rest, grows at
    ln|z| / T within 10 %; at 20 kHz every eigenvalue is inside and the run decays."""
    spec = paper.controller("im")
    study = held_study(paper, pose_of(paper, "home"))
    loop = SampledLoop.at_rest(ideal_board(paper, 5e3), spec)
    x_rest, _ = closed_loop_system(study, spec, 1e-4).initial_state()
    kick = np.zeros_like(x_rest)
    names = loop.system.state_names
    kick[names.index("plant.m1_per_m")] = 1e-9  # a straight link bent by 1e-9 1/m
    plant = [k for k, n in enumerate(names) if n.startswith("plant.")]
    typical = loop.system.typical_sizes[plant]
    for rate, unstable in ((5e3, True), (2e4, False)):
        z = loop.discretized(rate).eigenvalues
        dominant = z[np.argmax(np.abs(z))]
        predicted = math.log(abs(dominant)) * rate
        assert (predicted > 0) == unstable
        t, x = _board_run_from(study, spec, rate, x_rest + kick, 0.5)
        # the plant's distance from rest in typical sizes, its peaks over one period of the dominant mode
        distance = np.linalg.norm((x - x_rest)[:, plant] / typical, axis=1)
        period = 2 * math.pi / (abs(np.angle(dominant)) * rate)
        measured = _envelope_rate(t, distance, period, 0.1)
        print(f"{rate:g} Hz: growth rate {measured:.4g} 1/s, predicted {predicted:.4g} 1/s")
        if unstable:
            assert measured == pytest.approx(predicted, rel=0.10)
            assert np.abs(x[:, names.index("plant.m2_per_m")]).max() < 1e-3  # still small: the linear regime
        else:
            assert measured < 0
            assert distance[t > 0.4].max() < distance[t < 0.05].max()


@pytest.mark.slow
def test_analyze_on_a_board_linearizes_the_sampled_loop_not_a_held_constant(tmp_path, digital):
    """`pm3rrr analyze configs/digital.yaml --variant bs`: the continuous sections are those of the
    loop without the board (bs's elastic modes damped, as in continuous time), and the board's
    section holds the sampled loop: stable at 4 kHz with damped elastic modes, its lowest stable
    rate, the z-plane figure (before: the held torque linearized as a constant, undamped modes)."""
    import json

    from typer.testing import CliRunner

    from pm3rrr.cli.main import app

    out = tmp_path / "an"
    result = CliRunner().invoke(
        app, ["analyze", "configs/digital.yaml", "--variant", "bs", "--points", "5", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    data = json.loads((out / "analysis.json").read_text())
    without_board = linearize_at_rest(digital.model_copy(update={"implementation": None}), digital.controller("bs"))
    assert data["variants"]["bs"]["max_real_pole_home_1_s"] == pytest.approx(without_board.poles.real.max())
    assert data["variants"]["bs"]["max_real_pole_home_1_s"] < -1.0
    board = data["sampled"]["variants"]["bs"]
    assert board["home"]["stable"] and board["final"]["stable"]
    modes = board["home"]["elastic_modes"]
    assert len(modes) == 3 and min(m["damping_ratio"] for m in modes) > 0.005
    lowest = board["lowest_stable_rate"]["–"]["lowest_stable_hz"]
    assert 100.0 < lowest < 4000.0
    text = (out / "analysis.md").read_text()
    assert "## On the board: the sampled-data loop at 4 kHz" in text and "lowest stable rate" in text
    assert (out / "figures" / "analysis_zplane.png").stat().st_size > 1000
    assert "bs on the board (–): max |z| = 0.99" in result.output


def test_a_margin_sweep_of_the_rate_goes_beside_the_board_s_rates(tmp_path):
    """--margins of a sweep of implementation.sample_rate_hz: its manifest names the field, and the
    board's table shows the time-domain margin on the row of the variant's own discretization."""
    import json

    import pandas as pd

    from pm3rrr.study.report.analysis import read_margins
    from pm3rrr.study.report.sampledreport import time_domain_rate_margin

    pd.DataFrame(
        [
            {
                "variant": "im",
                "status": "bracketed",
                "margin": 31000.0,
                "fails_at": 29500.0,
                "criterion": "near_continuous",
            }
        ]
    ).to_parquet(tmp_path / "margins.parquet")
    (tmp_path / "manifest.json").write_text(
        json.dumps({"sweep": {"margin": {"field": "implementation.sample_rate_hz"}}})
    )
    table = read_margins(tmp_path)
    assert table.attrs["field"] == "implementation.sample_rate_hz"
    assert time_domain_rate_margin(table, "im") == "holds at 31 kHz, fails at 29.5 kHz [near_continuous]"
    assert time_domain_rate_margin(table, "bs") == "not in the sweep"
    (tmp_path / "manifest.json").write_text(json.dumps({"sweep": {"margin": {"field": "plant.stiffness_scale"}}}))
    assert time_domain_rate_margin(read_margins(tmp_path), "im") == ""
