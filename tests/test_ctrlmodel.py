"""The controllers' model (SPEC 3) against the plant and the rigid model."""

import casadi as ca
import numpy as np
from helpers import central_difference, random_poses


def test_order0_equals_the_rigid_model(plant, rigid, ctrl_model, rng):
    for pose in random_poses(rng, plant.derived.home_pose, 5):
        rate = rng.normal(scale=[0.5, 0.5, 2.0])
        o = ctrl_model.order0(pose, rate)
        m_plant = (plant.mass_matrix(np.r_[pose, 0, 0, 0]))[0:3, 0:3]
        m_rigid = rigid.mass_matrix(pose)
        np.testing.assert_allclose(np.array(o.m11), m_plant, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(np.array(o.m11), m_rigid, rtol=1e-12, atol=1e-15)
        # rigid acceleration under zero torque is -M11^-1 f1
        acc = rigid.derivative(np.r_[pose, rate], np.zeros(3))[3:6]
        np.testing.assert_allclose(
            -np.linalg.solve(np.array(o.m11), np.array(o.f1).ravel()), acc, rtol=1e-9, atol=1e-12
        )
        np.testing.assert_allclose(np.array(o.jac_theta_eta), plant.kinematics.jacobian_theta_eta(pose), rtol=1e-12)


def test_inverse_blocks_invert_the_mass_matrix(ctrl_model, plant, rng):
    pose = random_poses(rng, plant.derived.home_pose, 1)[0]
    blocks = [np.array(b) for b in ctrl_model.block_values(pose, [0.2, -0.1, 0.3], [0.1, 0.2, 0.3], [1.0, 2.0, 3.0])]
    m11, m12, m22, _, _, j11, j12, j22 = blocks
    mass = np.block([[m11, m12], [m12.T, m22]])
    inv = np.block([[j11, j12], [j12.T, j22]])
    np.testing.assert_allclose(mass @ inv, np.eye(6), atol=1e-9)


def _exact_pose(plant, theta, curvature, guess):
    """Solve IK_flexible(p, m) = theta for p by Newton (the plant's true pose)."""
    p = np.array(guess, float)
    for _ in range(30):
        res = plant.kinematics.inverse_flexible(p, curvature) - theta
        step = np.linalg.solve(plant.kinematics.jacobian_theta_q(p, curvature)[:, 0:3], res)
        p -= step
        if np.linalg.norm(step) < 1e-14:
            break
    return p


def test_first_order_pose_map_is_accurate_to_second_order(plant, ctrl_model):
    eta = plant.derived.home_pose + np.array([0.01, -0.005, 0.02])
    theta = plant.kinematics.inverse_rigid(eta)
    direction = np.array([0.8, -0.5, 0.3])
    errors = []
    for scale in (0.4, 0.2, 0.1, 0.05):
        m = scale * direction
        exact = _exact_pose(plant, theta, m, eta)
        approx = np.array(ctrl_model.first_order_pose(eta, m)).ravel()
        assert np.linalg.norm(exact - eta) > 10 * np.linalg.norm(exact - approx)  # first order captured
        errors.append(np.linalg.norm(exact - approx))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.05)  # halving m quarters the error: O(m^2)


def test_epsilon_derivatives_match_finite_differences(ctrl_model, plant):
    eta = plant.derived.home_pose + np.array([0.004, 0.006, -0.01])
    rate = np.array([0.3, -0.2, 1.0])
    o = ctrl_model.epsilon_derivatives(eta, rate)

    def f_terms(m, mdot):
        blocks = ctrl_model.block_values(eta, m, rate, mdot)
        return np.array(blocks[3]).ravel(), np.array(blocks[4]).ravel(), np.array(blocks[7])

    z = np.zeros(3)
    np.testing.assert_allclose(o["df1_dm"], central_difference(lambda m: f_terms(m, z)[0], z), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(o["df1_dmdot"], central_difference(lambda v: f_terms(z, v)[0], z), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(o["df2_dmdot"], central_difference(lambda v: f_terms(z, v)[1], z), rtol=1e-6, atol=1e-9)
    h = np.array([0.5, -0.2, 0.1])
    fd = (f_terms(1e-6 * h, z)[2] - f_terms(-1e-6 * h, z)[2]) / 2e-6
    np.testing.assert_allclose(np.array(ctrl_model.dj22_dm_along(eta, h)), fd, rtol=1e-5, atol=1e-6)


def test_reduced_h10_equals_the_papers_eq9(ctrl_model, plant, rng):
    """h10 = ((J22)0 k~)^-1 [(J12)0' J' tau0 - (J12)0' (f1)0 - (J22)0 (f2)0] (eq. 9, tau0 of eq. 20)
    equals the reduced form -((M12)0' eta'' + (f2)0) / k~ the controllers evaluate."""
    from pm3rrr.study.control.backstepping import backstepping_torque
    from pm3rrr.study.control.manifold import h10, h10_reduced

    for _ in range(5):
        eta = plant.derived.home_pose + rng.uniform(-1, 1, 3) * np.array([0.01, 0.01, 0.05])
        terms = ctrl_model.order0(eta, rng.uniform(-0.5, 0.5, 3))
        accel = ca.DM(rng.uniform(-20, 20, 3))
        k_tilde = rng.uniform(0.5, 2.0)
        paper = np.array(h10(terms, backstepping_torque(terms, accel), k_tilde)).ravel()
        reduced = np.array(h10_reduced(terms, accel, k_tilde)).ravel()
        np.testing.assert_allclose(reduced, paper, rtol=1e-9, atol=1e-12 * np.abs(paper).max())
