"""Controller pieces against hand-checkable facts (SPEC 4)."""

import numpy as np
import pytest
import scipy.linalg as sla

from pm3rrr.study.control.controller import controller_system
from pm3rrr.study.control.observer import observer_derivative, observer_poles
from pm3rrr.study.definitions.study import ControllerSpec, load_study
from pm3rrr.study.model.plant import PlantModel
from pm3rrr.study.run.engine import prepare_variant
from pm3rrr.study.systems.derived import flat_functions, jacobian_function
from pm3rrr.study.systems.solver import integrate


@pytest.fixture(scope="module")
def study():
    return load_study("configs/paper.yaml")


def _sensors(theta, theta_dot, m, eta_guess, m_dot=0.0) -> dict:
    """The controller's inputs by port name."""
    return {"theta": theta, "theta_dot": theta_dot, "m": m, "eta_guess": eta_guess, "m_dot": m_dot}


def _on_reference(plant, traj, t):
    ref = traj.evaluate([t])[0]
    theta = plant.kinematics.inverse_rigid(ref[0])
    theta_dot = plant.kinematics.jacobian_theta_eta(ref[0]) @ ref[1]
    return ref, theta, theta_dot


@pytest.mark.slow
def test_tau0_gives_the_designed_error_dynamics_on_the_rigid_plant(study, rigid):
    """Rigid plant + bs: e'' + (c1 + c2) e' + (c1 c2 + 1) e = 0 exactly."""
    hold_pose = np.array([0.1875, 0.10825317547305482, 0.0])
    hold = type(study).model_validate(
        {**study.model_dump(mode="json"), "trajectory": {"kind": "hold", "pose": list(hold_pose), "duration_s": 0.06}}
    )
    ctrl = controller_system(hold, hold.controller("bs"))
    kin = PlantModel(hold.plant).kinematics

    def rhs(t, y):
        eta, eta_dot = y[:3], y[3:]
        theta, theta_dot = kin.inverse_rigid(eta), kin.jacobian_theta_eta(eta) @ eta_dot
        tau = ctrl.evaluate(t, **_sensors(theta, theta_dot, np.zeros(3), eta))["tau"]
        return rigid.derivative(y, tau)

    e0 = np.array([2e-3, -1e-3, 0.01])
    times = np.linspace(0, 0.1, 201)
    traj = integrate(rhs, None, np.r_[hold_pose + e0, 0, 0, 0], 0.1, t_eval=times, rtol=1e-10, atol=1e-13)
    c1 = c2 = 50.0
    a = np.array([[0, 1], [-(c1 * c2 + 1), -(c1 + c2)]])
    expected = np.array([(sla.expm(a * t) @ np.vstack([e0, np.zeros(3)]))[0] for t in times])
    np.testing.assert_allclose(traj.x[:, :3] - hold_pose, expected, atol=1e-7 * np.abs(e0).max())


def test_h10_is_the_quasi_static_bending(study, plant, ctrl_model):
    """k~ h10 = -M12' eta'' - f2 at m = 0 (the curvature row of the EOM with m'' = 0)."""
    ctrl = controller_system(study, study.controller("sp"))
    traj = study.trajectory.build()
    for t in (0.01, 0.025, 0.045):
        ref, theta, theta_dot = _on_reference(plant, traj, t)
        out = ctrl.evaluate(t, **_sensors(theta, theta_dot, np.zeros(3), ref[0]))
        m11, m12, m22, f1, f2, *_ = (
            np.array(b) for b in ctrl_model.block_values(ref[0], np.zeros(3), ref[1], np.zeros(3))
        )
        quasi_static = (-m12.T @ ref[2] - f2.ravel()) / plant.derived.link_stiffness_nm3
        np.testing.assert_allclose(out["manifold_curvature"], quasi_static, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_slow_motion_follows_the_manifold(study):
    """Under a slow move with damped links the plant's curvature sits on eps^2 h10."""
    slow = type(study).model_validate(
        {
            **study.model_dump(mode="json"),
            "plant": {**study.plant.model_dump(mode="json"), "structural_damping_ratio": 0.3},
            "trajectory": {
                "kind": "poly9",
                "start": list(study.trajectory.start),
                "displacement": [0.03, 0.0, 0.0],
                "duration_s": 0.5,
            },
            "simulation": {**study.simulation.model_dump(), "t_stop_s": 0.5},
        }
    )
    loop, _ = prepare_variant(slow, slow.controller("bs"))
    times = np.linspace(0, 0.5, 501)
    y0 = np.concatenate([slow.trajectory.start, np.zeros(15)])
    traj = integrate(loop.derivative, loop.jacobian, y0, 0.5, t_eval=times, rtol=1e-8, atol=1e-10)
    manifold = loop.outputs_along(times, traj.x)["controller.manifold_curvature"]
    window = (times > 0.1) & (times < 0.4)
    curvature = traj.x[window, 3:6]
    assert np.abs(curvature).max() > 1e-3  # the links do bend
    np.testing.assert_allclose(curvature, manifold[window], atol=0.03 * np.abs(curvature).max())


def test_corrections_vanish_as_links_stiffen(study):
    """eps^2 tau2 shrinks like 1/k_s, the eps^4 h12 part of the curvature like 1/k_s^2 (so relative
    to eps^2 h10 like 1/k_s); k~ h10 stays the quasi-static bending."""
    norms, bending = [], []
    for scale in (1.0, 10.0, 100.0):
        stiff = study.model_copy(update={"plant": study.plant.scaled(stiffness_scale=scale)})
        plant = PlantModel(stiff.plant)
        ref, theta, theta_dot = _on_reference(plant, stiff.trajectory.build(), 0.03)
        sensors = _sensors(theta, theta_dot, np.zeros(3), ref[0])
        im = controller_system(stiff, stiff.controller("im")).evaluate(0.03, **sensors)
        sp = controller_system(stiff, stiff.controller("sp")).evaluate(0.03, **sensors)
        k_s = plant.derived.link_stiffness_nm3
        norms.append(
            (np.linalg.norm(im["eps2_tau2"]), np.linalg.norm(im["manifold_curvature"] - sp["manifold_curvature"]))
        )
        bending.append(k_s * sp["manifold_curvature"])
    norms = np.array(norms)
    assert np.all(norms[0] > 0)
    np.testing.assert_allclose(norms[0] / norms[1], [10.0, 100.0], rtol=1e-6)
    np.testing.assert_allclose(norms[1] / norms[2], [10.0, 100.0], rtol=1e-6)
    np.testing.assert_allclose(bending[0], bending[2], rtol=1e-9)


def test_observer_error_decays_at_the_designed_rate(study, plant):
    gains = study.controller("im").gains
    eps = plant.derived.epsilon
    poles = observer_poles(eps, gains.eps1, gains.h_p, gains.h_v)
    # the assembled controller's observer Jacobian has exactly these poles, three times each
    ctrl = controller_system(study, study.controller("im"))
    x0 = plant.rest_state(study.trajectory.start)
    theta, theta_dot = plant.motor(x0)
    u = ctrl.input_vector(**_sensors(theta, theta_dot, np.zeros(3), x0[:3]))
    jac = np.array(jacobian_function(ctrl.system, ())(0.0, np.zeros(6), u, ctrl.values, [])[0])
    eig = np.sort_complex(np.linalg.eigvals(jac))
    # H_p = 40, H_v = 400 give a double pole, so the computed eigenvalues split by ~sqrt(machine eps)
    np.testing.assert_allclose(eig, np.sort_complex(np.repeat(poles, 3)), rtol=1e-6)
    assert np.all(poles.real < -1e4)  # SPEC 8: ~ -20 / (eps eps1)
    # simulated error against a constant measurement decays like exp(A0 t / (eps eps1))
    measured = np.array([0.3, -0.2, 0.1])

    def rhs(t, z):
        d1, d2 = observer_derivative(measured, z[:3], z[3:], eps, gains.eps1, gains.h_p, gains.h_v)
        return np.r_[d1, d2]

    times = np.linspace(0, 5e-4, 51)
    sim = integrate(rhs, None, np.zeros(6), 5e-4, t_eval=times, rtol=1e-10, atol=1e-14)
    a0 = np.array([[-gains.h_p, 1.0], [-gains.h_v, 0.0]]) / (eps * gains.eps1)
    for t, z in zip(times, sim.x):
        err0 = np.array([-measured[0], 0.0])  # (Z1, Z2) = (X^f1 - X_f1, eps1 (X^f2 - 0)) scaled below
        expected = sla.expm(np.diag([1.0, 1.0 / gains.eps1]) @ a0 @ np.diag([1.0, gains.eps1]) * t) @ err0
        np.testing.assert_allclose([z[0] - measured[0], z[3]], expected, atol=1e-8)


def test_switching_and_cancelling_ablations_change_tau_f(study, plant):
    ref, theta, theta_dot = _on_reference(plant, study.trajectory.build(), 0.02)
    xhat = 1e-4 * np.array([1.0, -1.0, 0.5, 2.0, 1.0, -1.0])  # |S| < Delta2: inside the boundary layer
    base = study.controller("sp")
    out = {}
    for name, update in {"sat": {}, "sign": {"switching": "sign"}, "nc": {"stiffness_cancelling": False}}.items():
        spec = ControllerSpec.model_validate({**base.model_dump(), "name": name, **update})
        out[name] = controller_system(study, spec).evaluate(
            0.02, xhat, **_sensors(theta, theta_dot, np.zeros(3), ref[0])
        )["tauf"]
    assert not np.allclose(out["sat"], out["sign"])
    assert not np.allclose(out["sat"], out["nc"])


def test_manifold_rates_are_exact_time_derivatives_along_the_slow_loop(study, plant):
    """h10' from AD equals the finite-difference rate of h10 along the reference (e1 = 0)."""
    ctrl = controller_system(study, study.controller("sp"))
    traj = study.trajectory.build()
    eps = plant.derived.epsilon

    def h10_at(t):
        ref, theta, theta_dot = _on_reference(plant, traj, t)
        out = ctrl.evaluate(t, **_sensors(theta, theta_dot, np.zeros(3), ref[0]))
        return out["manifold_curvature"] / eps**2, -out["xf2_true"] / eps  # h10, h10' (mdot_true = 0)

    for t in (0.012, 0.03, 0.047):
        _, rate = h10_at(t)
        dt = 1e-6
        fd = (h10_at(t + dt)[0] - h10_at(t - dt)[0]) / (2 * dt)
        np.testing.assert_allclose(rate, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_observer_off_and_model_mismatch_ablations(study, plant):
    ref, theta, theta_dot = _on_reference(plant, study.trajectory.build(), 0.02)
    mdot = np.array([0.5, -0.2, 0.1])
    off = ControllerSpec.model_validate({**study.controller("im").model_dump(), "name": "off", "observer": False})
    out = controller_system(study, off).evaluate(
        0.02, np.ones(6), **_sensors(theta, theta_dot, np.zeros(3), ref[0], mdot)
    )
    assert np.all(out["xdot"] == 0)
    np.testing.assert_allclose(out["xf2_hat"], out["xf2_true"])  # X_f2 from the true mdot, not the observer
    heavy = ControllerSpec.model_validate(
        {**study.controller("bs").model_dump(), "name": "heavy", "model_mismatch": {"platform_mass_kg": 1.0}}
    )
    sensors = _sensors(theta, theta_dot, np.zeros(3), ref[0])
    nominal = controller_system(study, study.controller("bs")).evaluate(0.02, **sensors)["tau"]
    assert not np.allclose(controller_system(study, heavy).evaluate(0.02, **sensors)["tau"], nominal, rtol=1e-3)


def test_initial_observer_starts_at_the_measured_fast_variable(study, plant):
    """X^f1(0) = X_f1(0) from the gauges (here a bent start), X^f2(0) = 0."""
    ctrl = controller_system(study, study.controller("im"))
    x0 = plant.rest_state(study.trajectory.start)
    x0[3:6] = [0.05, -0.02, 0.01]
    theta, theta_dot = plant.motor(x0)
    sensors = _sensors(theta, theta_dot, x0[3:6], x0[:3])
    xhat0, _ = ctrl.initial_state(**sensors)
    measured = ctrl.evaluate(0.0, **sensors)["xf1_measured"]
    assert np.abs(measured).max() > 0.01
    np.testing.assert_allclose(xhat0, np.r_[measured, 0, 0, 0])


@pytest.mark.parametrize("variant", ["bs", "sp", "im"])
def test_the_fmus_flat_law_equals_the_engines_graph(study, plant, variant):
    """The FMUs' SX form of a controller (the law inlined, no derivative stop) computes what the
    engine's MX graph over the cached parts computes, outputs and observer derivative alike."""
    ctrl = controller_system(study, study.controller(variant))
    ref, theta, theta_dot = _on_reference(plant, study.trajectory.build(), 0.025)
    u = ctrl.input_vector(
        **_sensors(theta, theta_dot, np.array([0.01, -0.02, 0.03]), ref[0] + 1e-3, np.array([0.3, 0.1, -0.2]))
    )
    x = 1e-3 * np.array([1.0, -2.0, 0.5, 3.0, -1.0, 2.0])
    graph = ctrl.system.functions["dynamics"](0.025, x, u, ctrl.values, [])
    flat = flat_functions(ctrl.system)["dynamics"](0.025, x, u, ctrl.values, [])
    assert flat_functions(ctrl.system)["dynamics"].is_a("SXFunction")
    for got, want in zip(flat, graph):
        np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-11, atol=1e-11)
