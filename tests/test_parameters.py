import math

import numpy as np
import pytest
from pydantic import ValidationError

from pm3rrr.study.model.parameters import PlantParameters


def test_derived_quantities_follow_their_formulas(params):
    d = params.derived()
    b, t, l1 = params.section_height_m, params.section_thickness_m, params.active_length_m
    assert d.area_moment_m4 == pytest.approx(b * t**3 / 12)
    assert d.link_stiffness_nm3 == pytest.approx(params.youngs_modulus_pa * b * t**3 / 12 * l1 / 3)
    assert d.link_stiffness_nm3 == pytest.approx(4.2917, rel=1e-4)  # SPEC 8: k_s ~ 4.29 N m^3
    assert d.epsilon == pytest.approx(0.483, abs=1e-3)
    assert d.tip_shape_m2 == pytest.approx(l1**2 / 3)
    assert d.hub_inertia_kg_m2 == pytest.approx(400 * 2.841e-4)
    # shape moments equal the integrals of psi(s) = s^2 (3 l1 - s) / (6 l1)
    n = 20001
    ds = l1 / (n - 1)
    s = [k * ds for k in range(n)]
    psi = [x * x * (3 * l1 - x) / (6 * l1) for x in s]
    simpson = lambda f: ds / 3 * (f[0] + f[-1] + 4 * sum(f[1:-1:2]) + 2 * sum(f[2:-1:2]))  # noqa: E731
    assert d.shape_moment_s1 == pytest.approx(simpson([x * p for x, p in zip(s, psi)]), rel=1e-9)
    assert d.shape_moment_s2 == pytest.approx(simpson([p * p for p in psi]), rel=1e-9)


def test_home_pose_is_base_centroid(params):
    d = params.derived()
    assert d.home_pose[0] == pytest.approx(np.mean([a[0] for a in d.base_joints_m]))
    assert d.home_pose[1] == pytest.approx(np.mean([a[1] for a in d.base_joints_m]))
    assert d.home_pose[1] == pytest.approx(0.1875 / math.sqrt(3))


def test_sourced_values_keep_their_provenance():
    p = PlantParameters.model_validate({"active_length_m": {"value": 0.25, "source": "assumed"}, "reduction_ratio": 10})
    assert p.active_length_m == 0.25 and p.sources["active_length_m"] == "assumed"
    assert p.sources["reduction_ratio"] == "user"


@pytest.mark.parametrize("bad", [{"youngs_modulus_pa": -1.0}, {"working_mode": [1, 0, 1]}, {"lenght_m": 1.0}])
def test_bad_parameters_are_rejected(bad):
    with pytest.raises(ValidationError):
        PlantParameters.model_validate(bad)
