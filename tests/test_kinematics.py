import numpy as np
import pytest
from helpers import central_difference, random_poses

from pm3rrr.study.model.kinematics import KinematicsError, SingularPoseError, UnreachablePoseError, wrap_angle


def test_rigid_ik_fk_round_trip(plant, rng):
    kin, home = plant.kinematics, plant.derived.home_pose
    for pose in random_poses(rng, home, 25):
        theta = kin.inverse_rigid(pose)
        eta = kin.forward_rigid(theta, guess=home)
        np.testing.assert_allclose(eta, pose, atol=1e-11)
        np.testing.assert_allclose(wrap_angle(kin.inverse_rigid(eta) - theta), 0, atol=1e-11)


def test_home_pose_has_120_degree_symmetry(plant):
    d, kin = plant.derived, plant.kinematics
    theta = kin.inverse_rigid(d.home_pose)
    np.testing.assert_allclose(wrap_angle(np.roll(theta, -1) - theta - 2 * np.pi / 3), 0, atol=1e-12)
    # Turning a whole configuration by 120 deg about the base centroid maps leg i onto leg i+1.
    # The platform's joints are 3-fold symmetric too, so its angle phi stays; only (x, y) turn.
    pose = d.home_pose + np.array([0.012, -0.007, 0.05])
    turn = 2 * np.pi / 3
    rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    turned = np.r_[d.home_pose[:2] + rot @ (pose[:2] - d.home_pose[:2]), pose[2]]
    np.testing.assert_allclose(
        wrap_angle(kin.inverse_rigid(turned) - np.roll(kin.inverse_rigid(pose), 1) - turn), 0, atol=1e-12
    )


def test_flexible_ik_with_straight_links_is_rigid_ik(plant, rng):
    kin = plant.kinematics
    for pose in random_poses(rng, plant.derived.home_pose, 10):
        np.testing.assert_allclose(kin.inverse_flexible(pose, np.zeros(3)), kin.inverse_rigid(pose), atol=1e-14)


def test_bending_a_link_shifts_its_motor_angle_only(plant):
    """Bending leg 1 at fixed platform pose moves theta_1 only, by about -phi_l m / l1."""
    kin, d = plant.kinematics, plant.derived
    m = np.array([1e-3, 0.0, 0.0])
    dtheta = kin.inverse_flexible(d.home_pose, m) - kin.inverse_rigid(d.home_pose)
    assert dtheta[1] == dtheta[2] == 0.0
    assert dtheta[0] == pytest.approx(-d.tip_shape_m2 * m[0] / d.l1_m, rel=1e-3)


def test_jacobians_match_finite_differences(plant, rng):
    kin = plant.kinematics
    for pose in random_poses(rng, plant.derived.home_pose, 5):
        m = rng.uniform(-0.5, 0.5, 3)
        np.testing.assert_allclose(
            kin.jacobian_theta_eta(pose), central_difference(kin.inverse_rigid, pose), rtol=1e-6, atol=1e-8
        )
        q = np.r_[pose, m]
        fd = central_difference(lambda v: kin.inverse_flexible(v[:3], v[3:]), q)
        np.testing.assert_allclose(kin.jacobian_theta_q(pose, m), fd, rtol=1e-6, atol=1e-8)


def test_unreachable_pose_raises_with_the_leg_named(plant):
    with pytest.raises(UnreachablePoseError, match="leg 3"):
        plant.kinematics.inverse_rigid([0.1875, -0.2, 0.0])
    with pytest.raises(UnreachablePoseError):
        plant.kinematics.check_pose([2.0, 2.0, 0.0])


def test_near_singular_pose_raises(plant):
    """Leg 3 nearly stretched: reachable, but dtheta/deta blows up."""
    d, kin = plant.derived, plant.kinematics
    reach = d.l1_m + d.l2_m
    y = d.base_joints_m[2][1] - d.platform_radius_m - reach * (1 - 1e-9)
    pose = [d.base_joints_m[2][0], y, 0.0]
    kin.inverse_rigid(pose)  # still closes
    with pytest.raises(SingularPoseError, match="condition number"):
        kin.check_pose(pose)


def test_forward_kinematics_reports_impossible_motor_angles(plant):
    theta = plant.kinematics.inverse_rigid(plant.derived.home_pose) + np.array([2.5, -2.5, 2.5])
    with pytest.raises(KinematicsError):
        plant.kinematics.forward_rigid(theta, guess=plant.derived.home_pose)
