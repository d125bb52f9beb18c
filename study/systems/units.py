"""The units pm3rrr writes, in one table: how each is spelled, its SI base units, and the name
suffixes that carry it.

Units are spelled as FMI 2.0 model descriptions and the results' metadata spell them
(``N.m``, ``1/(m.s)``, ``kg.m2``; '1' is dimensionless).  Names of study fields, parameters and
result columns end in their unit (``platform_mass_kg``, ``tau1_nm``, ``t_ns``):
:func:`unit_of_name` reads it off.  A signal declares its unit itself (:class:`~.system.Signal`);
the suffix rule is for the columns, whose names are the results' contract.
"""

from __future__ import annotations

import math

#: unit -> (SI base-unit exponents, factor to SI)
UNITS: dict[str, tuple[dict[str, int], float]] = {
    "1": ({}, 1.0),
    "m": ({"m": 1}, 1.0),
    "rad": ({"rad": 1}, 1.0),
    "deg": ({"rad": 1}, math.pi / 180.0),
    "s": ({"s": 1}, 1.0),
    "ns": ({"s": 1}, 1e-9),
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
    "J": ({"kg": 1, "m": 2, "s": -2}, 1.0),
    "W": ({"kg": 1, "m": 2, "s": -3}, 1.0),
    "m/s2": ({"m": 1, "s": -2}, 1.0),
    "rad/s2": ({"rad": 1, "s": -2}, 1.0),
    "1/(m.s2)": ({"m": -1, "s": -2}, 1.0),
    "N.m2/s": ({"kg": 1, "m": 3, "s": -3}, 1.0),
}

#: unit of the time derivative of a state of each unit (an FMU's der(x) variables)
RATE_OF: dict[str, str] = {
    "m": "m/s",
    "rad": "rad/s",
    "1/m": "1/(m.s)",
    "m/s": "m/s2",
    "rad/s": "rad/s2",
    "1/(m.s)": "1/(m.s2)",
    "1": "1/s",
    "N.m2": "N.m2/s",
    "J": "W",
}

#: name suffix -> unit, longest suffixes first (so ``_per_m_s`` wins over ``_m_s`` and ``_s``)
SUFFIXES: tuple[tuple[str, str], ...] = (
    ("_nm_s_per_rad", "N.m.s/rad"),
    ("_kg_m3", "kg/m3"),
    ("_kg_m2", "kg.m2"),
    ("_per_m_s", "1/(m.s)"),
    ("_per_m", "1/m"),
    ("_rad_s", "rad/s"),
    ("_m_s", "m/s"),
    ("_per_s", "1/s"),
    ("_rad", "rad"),
    ("_deg", "deg"),
    ("_pa", "Pa"),
    ("_kg", "kg"),
    ("_nm", "N.m"),
    ("_ns", "ns"),
    ("_m", "m"),
    ("_s", "s"),
    ("_j", "J"),
    ("_w", "W"),
)


def unit_of_name(name: str) -> str:
    """The unit a name ends in ('1' if none); a vector suffix ``[k]`` is ignored."""
    base = name.split("[")[0]
    for suffix, unit in SUFFIXES:
        if base.endswith(suffix):
            return unit
    return "1"


def unit_suffix(unit: str) -> str:
    """The name suffix that spells ``unit`` (``N.m`` -> ``nm``), '' for a unit no suffix spells."""
    return next((suffix[1:] for suffix, u in SUFFIXES if u == unit), "")


def check_unit(unit: str) -> str:
    """``unit`` if the table defines it, else a ValueError naming this module."""
    if unit not in UNITS:
        raise ValueError(f"unit {unit!r} has no definition in study/systems/units.py")
    return unit
