"""Physics of the richer plant with foreshortening: the elbow's inward shift, energy conservation and the
work balance, the small-amplitude limit, the square law of the effect, and the 120 deg symmetry."""

import json

import casadi as ca
import numpy as np
import pytest

from pm3rrr.study.model.parameters import PlantParameters
from pm3rrr.study.model.plant import PlantModel, plant_body_map
from pm3rrr.study.run.openloop import simulate_open_loop

RICH = PlantParameters(modes_per_link=2, foreshortening=True)


@pytest.fixture(scope="module")
def rich():
    return PlantModel(RICH)


@pytest.fixture(scope="module")
def flat():
    return PlantModel(RICH.scaled(foreshortening=False))


def moving_state(plant):
    x = plant.rest_state(plant.derived.home_pose + np.array([0.005, -0.004, 0.03]))
    n = plant.n_q
    x[3:9] = [0.3, -0.2, 0.1, 0.02, -0.01, 0.015]  # mode 1 and mode 2 amplitudes [1/m]
    x[n : n + 3] = [0.2, -0.1, 0.5]
    x[n + 3 : n + 9] = [5.0, 0.0, -3.0, 20.0, -10.0, 5.0]
    return x


def test_elbow_moves_inward_by_half_the_integral_of_the_slope_squared(params):
    """One mode: e = l1^3 m^2 / 15 along the link, so the chord A_i B_i is l1 - l1^3 m^2 / 90 to second order
    (the paper's plant lengthens it by delta^2 / (2 l1) instead)."""
    d = params.derived()
    q = ca.SX.sym("q", 6)
    elbows = {fs: ca.Function("b", [q], [plant_body_map(d, q, 1, fs).elbows]) for fs in (False, True)}
    l1 = d.l1_m
    for m in (1e-3, 0.05, 0.3):
        q0 = np.r_[d.home_pose, m, -m, 0.5 * m]
        for fs, expected in ((True, l1 - l1**3 * m**2 / 90), (False, l1 + l1**3 * m**2 / 18)):
            b = np.array(elbows[fs](q0))
            chord = np.linalg.norm(b[0] - d.base_joints_m[0])
            exact = np.hypot(l1 - (l1**3 * m**2 / 15 if fs else 0.0), l1**2 * m / 3)
            assert abs(chord - exact) < 1e-15
            assert abs(chord - expected) < 1e-15 + l1**5 * m**4 / 100  # the next order is O(l1^5 m^4)


@pytest.mark.slow
def test_free_motion_conserves_energy_with_foreshortening(rich):
    x0 = moving_state(rich)
    traj = simulate_open_loop(rich, lambda t: np.zeros(3), x0, 0.01, rtol=1e-10, atol=1e-12, method="LSODA")
    energy = np.array([rich.total_energy(x) for x in traj.x])
    assert np.ptp(traj.x[:, 3]) > 0.1 and np.ptp(traj.x[:, 6]) > 1e-3  # both modes vibrate
    assert np.max(np.abs(energy - energy[0])) / energy[0] < 1e-7


def test_energy_change_equals_motor_work_with_foreshortening(rich):
    def torque(t):
        return np.array([0.5 * np.sin(60 * t), -0.3 * np.cos(40 * t), 0.4 * t / 0.1])

    traj = simulate_open_loop(
        rich, torque, moving_state(rich), 0.01, rtol=1e-10, atol=1e-12, track_work=True, method="LSODA"
    )
    n = 2 * rich.n_q
    gain = rich.total_energy(traj.x[-1, :n]) - rich.total_energy(traj.x[0, :n])
    work = traj.x[-1, n]
    assert abs(work) > 1e-4
    assert abs(gain - work) / abs(work) < 1e-6


@pytest.mark.slow
def test_damping_of_every_mode_dissipates():
    damped = PlantModel(RICH.scaled(structural_damping_ratio=0.05))
    traj = simulate_open_loop(
        damped, lambda t: np.zeros(3), moving_state(damped), 0.01, rtol=1e-9, atol=1e-12, method="LSODA"
    )
    energy = np.array([damped.total_energy(x) for x in traj.x])
    assert np.all(np.diff(energy) <= 1e-12 * energy[0]) and energy[-1] < 0.97 * energy[0]


def _torque(scale):
    return lambda t: scale * np.array([np.sin(300 * t), -0.8 * np.sin(200 * t), 0.6 * np.sin(250 * t)])


def _open_loop(plant, scale, t_stop=0.01):
    grid = np.linspace(0.0, t_stop, 21)
    x0 = plant.rest_state(plant.derived.home_pose)
    typical = np.r_[[1e-3] * 3, [0.1] * plant.n_elastic, [1.0] * 3, [10.0] * plant.n_elastic]
    return simulate_open_loop(
        plant, _torque(scale), x0, t_stop, t_eval=grid, rtol=1e-10, atol=1e-10 * scale * typical, method="LSODA"
    ).x


def test_small_amplitudes_follow_the_linear_model(rich, rng):
    """Near rest, x' = f(x0 + e v, e tau) departs from the linearised model e (A v + B tau) by O(e^2)."""
    x0 = rich.rest_state(rich.derived.home_pose)
    a, b = (np.array(m) for m in rich.rhs_jacobian(x0, np.zeros(3)))
    typical = np.r_[[1e-3] * 3, [0.1] * rich.n_elastic, [1.0] * 3, [10.0] * rich.n_elastic]
    for _ in range(3):
        v, tau = rng.normal(size=len(x0)) * typical, rng.normal(size=3)
        departures = []
        for e in (1e-2, 1e-3):
            linear = e * (a @ v + b @ tau)
            departures.append(np.abs(rich.derivative(x0 + e * v, e * tau) - linear).max() / np.abs(linear).max())
        assert departures[0] < 0.05
        assert departures[0] / departures[1] == pytest.approx(10.0, rel=0.1)  # first order in e, relatively


@pytest.mark.slow
def test_foreshortening_effect_grows_with_the_square_of_the_amplitude(rich, flat):
    """Under torques scaled by s, the platform's motion with and without foreshortening differs by O(s^2)."""
    diffs, sizes = [], []
    for scale in (0.25, 0.5):
        on, off = _open_loop(rich, scale), _open_loop(flat, scale)
        diffs.append(np.abs(on[:, :3] - off[:, :3]).max())
        sizes.append(np.abs(off[:, 3:6]).max())
    assert sizes[0] > 5e-4, sizes  # the links really bend
    assert diffs[1] / diffs[0] == pytest.approx(4.0, rel=0.05), diffs


def _turn_vector(plant, v):
    """A state's or derivative's entries turned by 120 deg: translations (and their rates) rotate, leg i
    takes leg i+1's place ((a1, a2, a3) -> (a3, a1, a2) for each mode and for the rates)."""
    n = plant.n_q
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    rot = np.array([[c, -s], [s, c]])
    y = np.array(v, float)
    for block in (0, n):
        y[block : block + 2] = rot @ v[block : block + 2]
        for k in range(plant.modes_per_link):
            leg = slice(block + 3 + 3 * k, block + 6 + 3 * k)
            y[leg] = np.roll(v[leg], 1)
    return y


def _turned(plant, x):
    """The state turned by 120 deg about the base centroid (a symmetry of the mechanism).  The platform's
    joints are 120 deg apart too, so once leg i+1 takes leg i's place its angle phi stays as it was."""
    centre = np.mean(plant.derived.base_joints_m, axis=0)
    y = _turn_vector(plant, x)
    y[0:2] = centre + _turn_vector(plant, np.r_[x[0:2] - centre, np.zeros(len(x) - 2)])[0:2]
    return y


def test_a_120_degree_turn_is_a_symmetry_of_the_rich_plant(rich):
    x = moving_state(rich)
    y = _turned(rich, x)
    np.testing.assert_allclose(rich.energy(y), rich.energy(x), rtol=1e-12)
    theta_x, rate_x = rich.motor(x)
    theta_y, rate_y = rich.motor(y)
    wrap = np.angle(np.exp(1j * (theta_y - np.roll(theta_x, 1) - 2 * np.pi / 3)))
    np.testing.assert_allclose(wrap, 0.0, atol=1e-12)
    np.testing.assert_allclose(rate_y, np.roll(rate_x, 1), rtol=1e-11, atol=1e-12)
    tau = np.array([0.3, -0.2, 0.1])
    turned_rate = _turn_vector(rich, rich.derivative(x, tau))
    np.testing.assert_allclose(
        rich.derivative(y, np.roll(tau, 1)), turned_rate, rtol=1e-9, atol=1e-9 * np.abs(turned_rate).max()
    )


def test_each_plant_structure_has_its_own_work_system_key(rich, flat, plant):
    """The open-loop work systems (and so their cached Jacobians) differ by structure, not only by numbers."""
    keys = [json.dumps(p.work_system().key, sort_keys=True) for p in (rich, flat, plant)]
    assert len(set(keys)) == 3
