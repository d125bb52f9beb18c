"""Physics validation of the plant (SPEC 2.2-2.3): mass matrix, AD Jacobians, energy, rigid limit."""

import numpy as np
import pytest
from helpers import central_difference, random_poses

from pm3rrr.study.model.modal import natural_frequencies_hz
from pm3rrr.study.model.plant import PlantModel
from pm3rrr.study.run.openloop import simulate_open_loop


def bent_moving_state(plant):
    x = plant.rest_state(plant.derived.home_pose + np.array([0.005, -0.004, 0.03]))
    x[3:6] = [0.3, -0.2, 0.1]  # curvatures [1/m]: tip deflections of a few mm
    x[6:9] = [0.2, -0.1, 0.5]
    x[9:12] = [5.0, 0.0, -3.0]
    return x


def test_mass_matrix_is_symmetric_positive_definite(plant, rng):
    for pose in random_poses(rng, plant.derived.home_pose, 20):
        q = np.r_[pose, rng.uniform(-1.0, 1.0, 3)]
        mass = plant.mass_matrix(q)
        np.testing.assert_allclose(mass, mass.T, rtol=0, atol=1e-14 * np.abs(mass).max())
        assert np.linalg.eigvalsh(mass).min() > 0


def test_rhs_jacobians_match_finite_differences(plant, rng):
    for _ in range(3):
        x = bent_moving_state(plant) + rng.normal(scale=[1e-3] * 3 + [0.1] * 3 + [0.1] * 3 + [1.0] * 3)
        tau = rng.normal(size=3)
        dfdx, dfdtau = (np.array(a) for a in plant.rhs_jacobian(x, tau))
        scale = np.r_[[1e-3] * 3, [1e-2] * 3, [1e-2] * 3, [1e-1] * 3]

        def along(z, x=x, tau=tau, scale=scale):
            return plant.derivative(x + scale * z, tau)

        fd_x = central_difference(along, np.zeros(12), h=1e-3) / scale
        np.testing.assert_allclose(dfdx, fd_x, rtol=1e-5, atol=1e-6 * np.abs(fd_x).max())
        fd_tau = central_difference(lambda u, x=x: plant.derivative(x, u), tau, h=1e-2)  # xdot is affine in tau
        np.testing.assert_allclose(dfdtau, fd_tau, rtol=1e-6, atol=1e-9)


@pytest.mark.slow
def test_free_motion_conserves_energy(plant):
    x0 = bent_moving_state(plant)
    traj = simulate_open_loop(plant, lambda t: np.zeros(3), x0, 0.1, rtol=1e-10, atol=1e-12)
    energy = np.array([plant.total_energy(x) for x in traj.x])
    assert np.ptp(traj.x[:, 3]) > 0.1  # it really vibrates
    assert np.max(np.abs(energy - energy[0])) / energy[0] < 1e-7


@pytest.mark.slow
def test_energy_change_equals_motor_work(plant):
    def torque(t):
        return np.array([0.5 * np.sin(60 * t), -0.3 * np.cos(40 * t), 0.4 * t / 0.1])

    traj = simulate_open_loop(plant, torque, bent_moving_state(plant), 0.1, rtol=1e-10, atol=1e-12, track_work=True)
    gain = plant.total_energy(traj.x[-1, :12]) - plant.total_energy(traj.x[0, :12])
    work = traj.x[-1, 12]
    assert abs(work) > 1e-3
    assert abs(gain - work) / abs(work) < 1e-6


@pytest.mark.slow
def test_damping_dissipates(params):
    damped = PlantModel(params.scaled(structural_damping_ratio=0.05, joint_friction_nm_s_per_rad=0.01))
    x0 = bent_moving_state(damped)
    traj = simulate_open_loop(damped, lambda t: np.zeros(3), x0, 0.05, rtol=1e-9, atol=1e-12)
    energy = np.array([damped.total_energy(x) for x in traj.x])
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert energy[-1] < 0.9 * energy[0]


@pytest.mark.slow
def test_stiff_links_follow_the_rigid_model(params, rigid):
    """k_s x 1e6: the platform moves like the rigid model under the same torques."""
    stiff = PlantModel(params.scaled(stiffness_scale=1e6))
    home = stiff.derived.home_pose

    def torque(t):
        return np.array([np.sin(60 * t), 0.8 - 0.8 * np.cos(40 * t), 6.0 * t])

    grid = np.linspace(0.0, 0.1, 101)
    flex = simulate_open_loop(
        stiff,
        torque,
        stiff.rest_state(home),
        0.1,
        t_eval=grid,
        rtol=1e-7,
        atol=np.r_[[1e-10] * 3, [1e-8] * 3, [1e-8] * 3, [1e-5] * 3],
    )
    ref = simulate_open_loop(rigid, torque, np.r_[home, 0, 0, 0], 0.1, t_eval=grid, rtol=1e-10, atol=1e-13)
    assert np.abs(ref.x[:, 0:2] - home[:2]).max() > 5e-4  # the platform really moved (> 0.5 mm)
    assert np.abs(flex.x[:, 0:3] - ref.x[:, 0:3]).max() < 1e-6


def test_locked_and_free_frequencies(plant, params):
    home = plant.derived.home_pose
    locked = natural_frequencies_hz(plant, home, "locked")
    free = natural_frequencies_hz(plant, home, "free")
    np.testing.assert_allclose(locked, [38.5, 38.5, 51.6], atol=0.1)  # SPEC 1 calibration
    # 120 deg symmetry makes a double mode; freeing the motors can only raise elastic modes (interlacing)
    assert locked[1] - locked[0] < 1e-6 * locked[0]
    assert np.all(free >= locked)
    stiffer = natural_frequencies_hz(PlantModel(params.scaled(stiffness_scale=4.0)), home, "locked")
    np.testing.assert_allclose(stiffer, 2 * locked, rtol=1e-9)


def test_plant_with_parameter_input_computes_the_same_dynamics(params, plant):
    """The FMU form (parameters as an input) and the constant-folded form are one model."""
    symbolic = PlantModel(params, parameter_input=True)
    x = bent_moving_state(plant)
    tau = np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(symbolic.derivative(x, tau), plant.derivative(x, tau), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(symbolic.jacobian(x, tau), plant.jacobian(x, tau), rtol=1e-10, atol=1e-9)
    other = params.scaled(active_length_m=0.22)
    vec = other.to_vector()
    np.testing.assert_allclose(
        np.array(symbolic.rhs(x, tau, vec)).ravel(), PlantModel(other).derivative(x, tau), rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("structure", [{}, {"modes_per_link": 2, "foreshortening": True}])
def test_velocity_terms_equal_the_christoffel_form_of_the_mass_matrix(params, plant, rng, structure):
    """c is built from T (d(dT/dqdot)/dq qdot - dT/dq); it must equal the textbook form from M,
    (dM/dq qdot) qdot - 1/2 d(qdot' M qdot)/dq, at bent, moving states (to rounding)."""
    import casadi as ca

    model = PlantModel(params.model_copy(update=structure)) if structure else plant
    t = model.terms
    momentum = t.mass_matrix @ t.qdot
    textbook = ca.jtimes(momentum, t.q, t.qdot) - 0.5 * ca.gradient(ca.dot(t.qdot, momentum), t.q)
    both = ca.Function("c", [t.q, t.qdot], [t.velocity_terms, textbook])
    n = t.q.shape[0]
    bent = bent_moving_state(plant)[:6]  # motor angles and curvatures; further amplitudes drawn below
    for _ in range(5):
        q = np.r_[bent, rng.uniform(-0.5, 0.5, n - 6)] + rng.normal(scale=1e-3, size=n)
        qdot = rng.normal(scale=3.0, size=n)
        ours, reference = (np.array(v).ravel() for v in both(q, qdot))
        assert np.abs(reference).max() > 1.0  # not a trivial state
        np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-12 * np.abs(reference).max())
