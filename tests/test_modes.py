"""The richer plant's assumed modes: the basis, one link against Euler-Bernoulli, the mechanism's
frequencies as modes are added, the strain gauges, the state table and the default plant."""

import numpy as np
import pytest
from numpy.polynomial import Polynomial

from pm3rrr.study.model.beam import euler_bernoulli_frequencies_hz, frequency_equation, ritz_link_frequencies_hz
from pm3rrr.study.model.lagrangian import link_shapes
from pm3rrr.study.model.modal import natural_frequencies_hz
from pm3rrr.study.model.modes import dimensionless_basis, gauge_weights, shape_integrals
from pm3rrr.study.model.parameters import PlantParameters
from pm3rrr.study.model.plant import (
    PLANT_STATES,
    STATE_NAMES,
    PlantModel,
    gauge_readings,
    plant_states,
    plant_system,
    rest_state,
)


def _frequencies(n_modes: int) -> tuple[np.ndarray, np.ndarray]:
    plant = PlantModel(PlantParameters(modes_per_link=n_modes))
    home = plant.derived.home_pose
    return natural_frequencies_hz(plant, home, "locked"), natural_frequencies_hz(plant, home, "free")


@pytest.fixture(scope="module")
def frequencies():
    return {n: _frequencies(n) for n in (1, 2, 3)}


def test_first_mode_is_the_papers_psi_and_the_basis_is_strain_orthonormal():
    basis = dimensionless_basis(4)
    xi = np.linspace(0, 1, 11)
    np.testing.assert_allclose(basis[0](xi), xi**2 * (3 - xi) / 6, rtol=0, atol=1e-15)
    s = shape_integrals(4)
    np.testing.assert_allclose(s.strain, np.eye(4) / 3, atol=1e-12)
    np.testing.assert_allclose(
        [s.tip[0], s.s1[0], s.s2[0, 0], s.shortening[0, 0]], [1 / 3, 11 / 120, 11 / 420, 2 / 15], rtol=1e-13
    )
    for p in basis:  # clamped: w(0) = w'(0) = 0
        assert abs(p(0.0)) < 1e-15 and abs(p.deriv()(0.0)) < 1e-15
    # span{P_1..P_n} = span{xi^2..xi^(n+1)} for n >= 2 (P_1 is cubic): nested spaces, so Rayleigh-Ritz
    # converges from above
    for n in range(1, 5):
        assert max(len(p.coef) for p in dimensionless_basis(n)) == max(n, 2) + 2
        assert dimensionless_basis(n) == dimensionless_basis(4)[:n]
    # the higher modes are strain-orthogonal to the tip-load shape, so they leave the tip where it is
    np.testing.assert_array_equal(s.tip[1:], 0.0)


def test_spin_integral_is_the_double_integral_it_stands_for():
    """int_0^1 xi u(xi) dxi with u(xi) = 1/2 int_0^xi P_j' P_k': the centrifugal term of the foreshortening."""
    basis, s = dimensionless_basis(3), shape_integrals(3)
    for j in range(3):
        for k in range(3):
            u = (basis[j].deriv() * basis[k].deriv()).integ() * 0.5  # u(0) = 0
            inner = (Polynomial([0, 1]) * u).integ()
            assert abs(float(inner(1.0)) - 0.5 * s.spin[j, k]) < 1e-14


def test_modes_per_link_is_bounded():
    with pytest.raises(ValueError, match="1..4"):
        dimensionless_basis(5)
    with pytest.raises(ValueError):
        PlantParameters(modes_per_link=0)
    with pytest.raises(ValueError):
        PlantParameters(modes_per_link=5)


def test_frequency_equation_gives_the_classical_clamped_free_roots():
    assert abs(frequency_equation(1.875104068711961, 0.0)) < 1e-12
    exact = euler_bernoulli_frequencies_hz(PlantParameters(), 4)
    np.testing.assert_allclose(
        exact / exact[0], (np.array([1.875104069, 4.694091133, 7.854757438, 10.99554073]) / 1.875104069) ** 2, rtol=1e-8
    )


@pytest.mark.parametrize("tip_mass_kg", [0.0, 0.1, 0.5])
def test_one_link_converges_from_above_to_euler_bernoulli(tip_mass_kg):
    params = PlantParameters()
    exact = euler_bernoulli_frequencies_hz(params, 4, tip_mass_kg)
    previous = None
    for n in range(1, 5):
        ritz = ritz_link_frequencies_hz(params, n, tip_mass_kg)
        assert np.all(ritz >= exact[:n] * (1 - 1e-12))  # Rayleigh-Ritz bounds from above
        if previous is not None:
            assert np.all(ritz[: n - 1] <= previous * (1 + 1e-12))  # and falls as modes are added
        previous = ritz
    np.testing.assert_allclose(previous[0], exact[0], rtol=3e-6)
    np.testing.assert_allclose(previous[1], exact[1], rtol=1e-2)
    assert ritz_link_frequencies_hz(params, 1, tip_mass_kg)[0] > exact[0] * (1 + 1e-5)  # one mode is not exact


def test_mechanism_frequencies_fall_as_modes_are_added(frequencies):
    for motors in (0, 1):
        for n in (2, 3):
            coarse, fine = frequencies[n - 1][motors], frequencies[n][motors]
            assert len(fine) == 3 * n
            assert np.all(fine[: len(coarse)] <= coarse * (1 + 1e-9))  # interlacing: nested Ritz spaces
    locked3, _ = frequencies[3]
    np.testing.assert_allclose(locked3[:3], [38.44, 38.44, 51.53], atol=0.01)
    np.testing.assert_allclose(locked3[3:6], [471.3, 471.3, 486.2], atol=0.5)
    for locked, free in frequencies.values():
        assert np.all(free >= locked * (1 - 1e-12))  # freeing the motors raises each elastic mode
        assert abs(locked[1] - locked[0]) < 1e-6 * locked[0]  # the 120 deg symmetry's double mode


def test_gauges_read_the_one_mode_coordinate():
    weights = gauge_weights(3)
    assert weights[0] == 1.0
    amplitudes = np.arange(1.0, 10.0)
    reading = gauge_readings(amplitudes, 3)
    s = shape_integrals(3)
    expected = sum(s.gauge[k] * amplitudes[3 * k : 3 * k + 3] for k in range(3)) / s.gauge[0]
    np.testing.assert_allclose(reading, expected, rtol=1e-15)
    np.testing.assert_array_equal(gauge_readings(amplitudes[:3], 1), amplitudes[:3])  # the paper's signal, as is


def test_state_table_grows_with_the_modes_and_keeps_the_papers_names():
    assert tuple(s.name for s in PLANT_STATES) == STATE_NAMES
    two = plant_states(2)
    assert len(two) == 18
    names = [s.name for s in two]
    assert names[:6] == list(STATE_NAMES[:6]) and names[6:9] == ["m1_2_per_m", "m2_2_per_m", "m3_2_per_m"]
    assert names[9:15] == list(STATE_NAMES[6:12]) and names[15] == "m1_2dot_per_m_s"
    assert all(s.unit == "1/m" for s in two[3:9])
    system = plant_system(PlantParameters(modes_per_link=2, foreshortening=True)).system
    assert system.n_states == 18 and [p.size for p in system.outputs][:4] == [3, 3, 3, 3]
    assert system.key != plant_system(PlantParameters()).system.key
    assert len(rest_state([0.1, 0.1, 0.0], 3)) == 24


def test_link_shapes_take_the_papers_values_for_mode_one(params):
    d = params.derived()
    shapes = link_shapes(d, 2)
    assert shapes.tip_m2[0] is d.tip_shape_m2 and shapes.s1[0] is d.shape_moment_s1
    assert shapes.s2[0][0] is d.shape_moment_s2 and shapes.tip_m2[1] == 0
