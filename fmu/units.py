"""Units of the FMU variables: names as written in modelDescription.xml, with their SI base units.

Study names carry their unit as a suffix (``_m``, ``_kg_m2`` ...); :func:`unit_of_name` reads it.
"""
from __future__ import annotations

import math

#: unit name -> (SI base-unit exponents, factor to SI, offset)
UNIT_DEFINITIONS: dict[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),  # dimensionless (FMI 2.0: every unit a variable names must be defined here)
    "m": ({"m": 1}, 1.0),
    "rad": ({"rad": 1}, 1.0),
    "deg": ({"rad": 1}, math.pi / 180.0),
    "s": ({"s": 1}, 1.0),
    "1/s": ({"s": -1}, 1.0),
    "m/s": ({"m": 1, "s": -1}, 1.0),
    "rad/s": ({"rad": 1, "s": -1}, 1.0),
    "1/m": ({"m": -1}, 1.0),
    "1/(m.s)": ({"m": -1, "s": -1}, 1.0),
    "N.m": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "N.m2": ({"kg": 1, "m": 3, "s": -2}, 1.0),
    "kg": ({"kg": 1}, 1.0),
    "kg/m3": ({"kg": 1, "m": -3}, 1.0),
    "kg.m2": ({"kg": 1, "m": 2}, 1.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0),
    "N.m.s/rad": ({"kg": 1, "m": 2, "s": -1, "rad": -1}, 1.0),
}

#: name suffix -> unit (longest suffixes first)
_SUFFIXES = (
    ("_nm_s_per_rad", "N.m.s/rad"), ("_kg_m3", "kg/m3"), ("_kg_m2", "kg.m2"), ("_per_m_s", "1/(m.s)"),
    ("_per_m", "1/m"), ("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_per_s", "1/s"), ("_rad", "rad"),
    ("_deg", "deg"), ("_pa", "Pa"), ("_kg", "kg"), ("_nm", "N.m"), ("_m", "m"), ("_s", "s"),
)


def unit_of_name(name: str) -> str:
    """The unit a study name ends in ('' = dimensionless); vector suffixes ``[k]`` are ignored."""
    base = name.split("[")[0]
    for suffix, unit in _SUFFIXES:
        if base.endswith(suffix):
            return unit
    return ""


def check_unit(unit: str) -> str:
    if unit and unit not in UNIT_DEFINITIONS:
        raise ValueError(f"unit {unit!r} has no definition in fmu/units.py")
    return unit
