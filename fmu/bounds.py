"""Bounds (min, max) of every FMU parameter: the study's validation limits where it has them, and
generous physical ranges otherwise, so that an importer can never set e.g. a joint angle of -1e30.

The glue refuses a value outside [min, max] with fmi2Error and a message naming the parameter.
"""
from __future__ import annotations

import math

#: plant parameter field -> (min, max); lower bounds follow PlantParameters (0 where it says > 0)
PLANT_BOUNDS: dict[str, tuple[float, float]] = {
    "base_side_m": (0.0, 10.0),
    "platform_radius_m": (0.0, 10.0),
    "platform_joint_angles_deg": (-360.0, 360.0),
    "active_length_m": (0.0, 10.0),
    "passive_length_m": (0.0, 10.0),
    "section_height_m": (0.0, 1.0),
    "section_thickness_m": (0.0, 1.0),
    "youngs_modulus_pa": (0.0, 1e13),
    "density_kg_m3": (0.0, 1e5),
    "motor_reducer_inertia_kg_m2": (0.0, 10.0),
    "reduction_ratio": (0.0, 1e4),
    "platform_mass_kg": (0.0, 1e4),
    "platform_inertia_kg_m2": (0.0, 1e3),
    "working_mode": (-1.0, 1.0),
    "structural_damping_ratio": (0.0, 10.0),
    "joint_friction_nm_s_per_rad": (0.0, 1e6),
    "stiffness_scale": (0.0, 1e6),
}
POSE_BOUNDS = ((-10.0, 10.0), (-10.0, 10.0), (-2 * math.pi, 2 * math.pi))  # x m, y m, phi rad
GAIN_MAX = 1e12
DURATION_MAX_S = 1e4
EPS_SCALE_MAX = 1e6


def plant_bounds(field_name: str) -> tuple[float, float]:
    try:
        return PLANT_BOUNDS[field_name]
    except KeyError:  # a new PlantParameters field must get its range here
        raise KeyError(f"fmu/bounds.py: no bounds for plant parameter {field_name!r}") from None


def controller_bounds(name: str) -> tuple[float, float]:
    """Bounds of a controller parameter that is no controller-model plant parameter."""
    if name.startswith("gain_"):
        return 0.0, GAIN_MAX
    if name == "epsilon_sq_scale":
        return 0.0, EPS_SCALE_MAX
    if name == "trajectory_duration_s":
        return 0.0, DURATION_MAX_S
    for prefix, scale in (("trajectory_start[", 1.0), ("trajectory_displacement[", 2.0)):
        if name.startswith(prefix):
            lo, hi = POSE_BOUNDS[int(name[len(prefix):-1]) - 1]
            return scale * lo, scale * hi
    raise KeyError(f"fmu/bounds.py: no bounds for controller parameter {name!r}")
