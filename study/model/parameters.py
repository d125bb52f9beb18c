"""Plant parameters of the planar 3RRR manipulator (SPEC section 1).

Each parameter may be written in YAML either as a plain number or as
``{value: ..., source: paper|assumed, note: ...}`` so that a study file states
where every number comes from.  Derived quantities (section moment I, link
stiffness k_s, tip shape value phi_l, reflected hub inertia J_h, epsilon) are
always computed here and never typed in.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from pm3rrr.study.systems.signals import Signal

from .modes import MAX_MODES_PER_LINK
from .record import StudyRecord

Source = Literal["paper", "assumed", "user"]


class Sourced(StudyRecord):
    """A number with its provenance."""

    value: float | list[float]
    source: Source = "user"
    note: str = ""


def _split_sourced(data: Any) -> tuple[dict, dict]:
    """Turn ``{name: Sourced-or-number}`` into plain values and a provenance map."""
    values, sources = {}, {}
    for key, item in data.items():
        if isinstance(item, dict) and "value" in item and key not in STRUCTURE_FIELDS:  # options are plain
            s = Sourced.model_validate(item)
            values[key], sources[key] = s.value, s.source
        elif key in STRUCTURE_FIELDS:  # the plant's structure, not a number with a provenance
            values[key] = item
        else:
            values[key], sources[key] = item, "user"
    return values, sources


def unit_field(default: Any, description: str, unit: str | tuple[str, ...], **bounds: Any) -> Any:
    """A pydantic field with its unit (in the JSON Schema as ``unit``; one per entry of a tuple of
    mixed units) and its bounds: the one place a parameter's description, unit, default and bounds
    are stated (the study loader, the JSON Schema, the systems' parameter signals and the FMUs all
    read them here)."""
    return Field(
        default,
        description=description,
        json_schema_extra={"unit": unit if isinstance(unit, str) else list(unit)},
        **bounds,
    )


#: angles in degrees, positions and lengths in metres: bounds wide enough for any planar 3RRR
Angle = Annotated[float, Field(ge=-360.0, le=360.0)]
ElbowSign = Annotated[int, Field(ge=-1, le=1)]


class PlantParameters(StudyRecord):
    """Physical parameters, SI units (the suffix of each name gives the unit)."""

    model_config = ConfigDict(frozen=True)

    base_side_m: float = unit_field(0.375, "side L_b of the base triangle A1A2A3", "m", gt=0, le=10.0)
    platform_radius_m: float = unit_field(0.065, "radius r_p of the platform joints C_i", "m", gt=0, le=10.0)
    platform_joint_angles_deg: tuple[Angle, Angle, Angle] = unit_field(
        (210.0, 330.0, 90.0), "angles alpha_i of c_i in the platform frame", "deg"
    )
    active_length_m: float = unit_field(0.20, "active (flexible) link length l1", "m", gt=0, le=10.0)
    passive_length_m: float = unit_field(0.20, "passive (rigid) link length l2", "m", gt=0, le=10.0)
    section_height_m: float = unit_field(0.030, "link section height b (out of plane)", "m", gt=0, le=1.0)
    section_thickness_m: float = unit_field(0.005, "link thickness t (in-plane bending)", "m", gt=0, le=1.0)
    youngs_modulus_pa: float = unit_field(206e9, "Young's modulus E", "Pa", gt=0, le=1e13)
    density_kg_m3: float = unit_field(7850.0, "material density rho", "kg/m3", gt=0, le=1e5)
    motor_reducer_inertia_kg_m2: float = unit_field(2.841e-4, "J_mg, motor side", "kg.m2", ge=0, le=10.0)
    reduction_ratio: float = unit_field(20.0, "reducer ratio i_g", "1", gt=0, le=1e4)
    platform_mass_kg: float = unit_field(0.5, "platform mass m_p", "kg", gt=0, le=1e4)
    platform_inertia_kg_m2: float = unit_field(6.25e-4, "platform centroidal inertia I_p", "kg.m2", gt=0, le=1e3)
    working_mode: tuple[ElbowSign, ElbowSign, ElbowSign] = unit_field((1, 1, 1), "elbow sign sigma_i per leg", "1")
    structural_damping_ratio: float = unit_field(0.0, "zeta_s of each clamped link", "1", ge=0, le=10.0)
    joint_friction_nm_s_per_rad: float = unit_field(0.0, "viscous motor friction b_theta", "N.m.s/rad", ge=0, le=1e6)
    stiffness_scale: float = unit_field(1.0, "multiplies k_s (rigid-limit studies)", "1", gt=0, le=1e6)
    # the plant's structure (not numbers of the parameter vector): the richer plant of docs/fidelity.md
    modes_per_link: int = Field(
        1,
        ge=1,
        le=MAX_MODES_PER_LINK,
        description="assumed modes per active link "
        "(1: the paper's psi; more: a Rayleigh-Ritz polynomial basis, docs/model.md)",
    )
    foreshortening: bool = Field(
        False,
        description="the active links' axial shortening at the elbow, "
        "1/2 int w'^2 ds, and its geometric stiffening, to second order",
    )

    # provenance of each value; filled from the YAML, not a physical parameter
    sources: dict[str, Source] = Field(default_factory=dict, exclude=False)

    @model_validator(mode="before")
    @classmethod
    def _unwrap_sources(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        given_sources = data.pop("sources", {}) or {}
        values, sources = _split_sourced(data)
        values["sources"] = {**sources, **given_sources}
        return values

    @field_validator("working_mode")
    @classmethod
    def _modes_are_signs(cls, v: tuple[int, int, int]) -> tuple[int, int, int]:
        if any(s not in (-1, 1) for s in v):
            raise ValueError("each working mode sigma_i must be +1 or -1")
        return v

    def derived(self) -> DerivedPlant:
        return DerivedPlant.from_parameters(self)

    def to_vector(self) -> np.ndarray:
        """The parameters as one vector, in the order of :data:`VECTOR_FIELDS`."""
        out: list[float] = []
        for name, n in VECTOR_FIELDS:
            value = getattr(self, name)
            out += [float(v) for v in value] if n > 1 else [float(value)]
        return np.array(out)

    def scaled(self, **changes: Any) -> PlantParameters:
        """A validated copy with some values changed (e.g. ``stiffness_scale=1e6``)."""
        return PlantParameters.model_validate({**self.model_dump(), **changes})


#: Fields that set the plant's structure (its state size and equations), not numbers of the vector.
STRUCTURE_FIELDS = ("modes_per_link", "foreshortening")

#: Order of the physical parameters in the vector form (CasADi functions and FMUs take it as input).
VECTOR_FIELDS: tuple[tuple[str, int], ...] = (
    ("base_side_m", 1),
    ("platform_radius_m", 1),
    ("platform_joint_angles_deg", 3),
    ("active_length_m", 1),
    ("passive_length_m", 1),
    ("section_height_m", 1),
    ("section_thickness_m", 1),
    ("youngs_modulus_pa", 1),
    ("density_kg_m3", 1),
    ("motor_reducer_inertia_kg_m2", 1),
    ("reduction_ratio", 1),
    ("platform_mass_kg", 1),
    ("platform_inertia_kg_m2", 1),
    ("working_mode", 3),
    ("structural_damping_ratio", 1),
    ("joint_friction_nm_s_per_rad", 1),
    ("stiffness_scale", 1),
)


def vector_names() -> list[str]:
    """Names of the entries of :meth:`PlantParameters.to_vector` (vector fields get 1-based suffixes)."""
    names = []
    for name, n in VECTOR_FIELDS:
        names += [name] if n == 1 else [f"{name}[{k + 1}]" for k in range(n)]
    return names


N_PARAMETERS = sum(n for _, n in VECTOR_FIELDS)


def _bounds(metadata) -> tuple[float, float]:
    """(minimum, maximum) of pydantic/annotated-types constraints (> and >= both give the minimum)."""
    low, high = -math.inf, math.inf
    for meta in metadata:
        for attr in ("gt", "ge"):
            if getattr(meta, attr, None) is not None:
                low = max(low, float(getattr(meta, attr)))
        for attr in ("lt", "le"):
            if getattr(meta, attr, None) is not None:
                high = min(high, float(getattr(meta, attr)))
    return low, high


def field_signals(
    model: type[BaseModel],
    field_name: str,
    name: str | None = None,
    description: str | None = None,
    variability: str = "fixed",
) -> tuple[Signal, ...]:
    """The entries of a pydantic field as parameter signals: its description, unit and bounds (one
    per entry of a tuple field, named ``name[k]``; the bounds of a tuple are its items')."""
    info = model.model_fields[field_name]
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    unit = extra.get("unit", "1")
    if not isinstance(unit, (str, list)):
        raise TypeError(f"{model.__name__}.{field_name}: its unit must be a string or a list of strings")
    text = (info.description or field_name) if description is None else description
    name = name or field_name
    if typing.get_origin(info.annotation) is not tuple:
        low, high = _bounds(info.metadata)
        default = info.default
        typical = abs(float(default)) if isinstance(default, (int, float)) and default else 1.0
        return (Signal(name, unit, text, typical, low, high, variability),)
    default = info.default if isinstance(info.default, tuple) else None
    names = [f"{name}[{k + 1}]" for k in range(len(typing.get_args(info.annotation)))]
    return tuple_signals(
        info.annotation, names, unit if isinstance(unit, str) else [str(u) for u in unit], text, default, variability
    )


def tuple_signals(
    annotation,
    names: list[str],
    unit: str | typing.Sequence[str],
    description: str,
    default=None,
    variability: str = "fixed",
) -> tuple[Signal, ...]:
    """Signals of the items of a ``tuple[Annotated[...], ...]`` type with their bounds (``unit`` one
    for all or one per item)."""
    out = []
    for k, item in enumerate(typing.get_args(annotation)):
        low, high = _bounds([m for extra in typing.get_args(item)[1:] for m in getattr(extra, "metadata", [extra])])
        value = float(default[k]) if default is not None else 0.0
        entry_unit = unit if isinstance(unit, str) else unit[k]
        out.append(Signal(names[k], entry_unit, description, abs(value) or 1.0, low, high, variability))
    return tuple(out)


def plant_parameter_signals(prefix: str = "", description: str = "{}") -> tuple[Signal, ...]:
    """The plant parameter vector (order :data:`VECTOR_FIELDS`) as signals, named ``prefix + name``;
    ``description`` formats each field's description (a controller's model copy says so)."""
    out: list[Signal] = []
    for field_name, _ in VECTOR_FIELDS:
        text = description.format(PlantParameters.model_fields[field_name].description)
        out += field_signals(PlantParameters, field_name, prefix + field_name, text)
    return tuple(out)


def _point(x, y):
    """A 2-vector: numpy for numbers, CasADi for expressions."""
    if isinstance(x, (int, float)) and isinstance(y, (int, float)):
        return np.array([float(x), float(y)])
    import casadi as ca

    return ca.vertcat(x, y)


#: a number, or a CasADi expression of a symbolic parameter vector
Scalar = Any


@dataclass(frozen=True)
class DerivedPlant:
    """Quantities computed from the plant parameters (SPEC 1 and 2.2).

    Every entry is a float, or a CasADi expression when built by
    :meth:`from_vector` from a symbolic parameter vector; the model builders
    accept both, so one implementation yields numeric models and functions with
    functions of the parameter vector (the systems, the FMUs).
    """

    base_joints_m: list  # three (2,) A_i
    platform_joints_m: list  # three (2,) c_i in the platform frame
    platform_radius_m: Scalar
    l1_m: Scalar
    l2_m: Scalar
    section_thickness_m: Scalar
    area_moment_m4: Scalar  # I = b t^3 / 12
    link_stiffness_nm3: Scalar  # k_s = E I l1 / 3
    tip_shape_m2: Scalar  # phi_l = psi(l1) = l1^2 / 3 (tip deflection per unit root curvature)
    mass_per_length_kg_m: Scalar  # mu1 = rho b t
    shape_moment_s1: Scalar  # S1 = int s psi ds = 11 l1^4 / 120
    shape_moment_s2: Scalar  # S2 = int psi^2 ds = 11 l1^5 / 420
    active_mass_kg: Scalar
    passive_mass_kg: Scalar
    hub_inertia_kg_m2: Scalar  # J_h = i_g^2 J_mg (reflected to the reducer output)
    platform_mass_kg: Scalar
    platform_inertia_kg_m2: Scalar
    joint_friction_nm_s_per_rad: Scalar
    curvature_damping: Scalar  # c_s = 2 zeta_s sqrt(k_s mu1 S2)
    epsilon: Scalar  # epsilon = 1/sqrt(k_s) (paper eq. 2, k_s in SI)
    sigma: list
    home_pose: Scalar  # p0 = (L_b/2, L_b/(2 sqrt 3), 0)

    @classmethod
    def from_parameters(cls, p: PlantParameters) -> DerivedPlant:
        return cls.from_vector(list(p.to_vector()))

    @classmethod
    def from_vector(cls, v) -> DerivedPlant:
        """Build from the parameter vector (floats or CasADi scalars, order :data:`VECTOR_FIELDS`)."""
        import casadi as ca  # here: reading and validating a study needs no CasADi

        (lb, r_p, a1, a2, a3, l1, l2, b, t, e_mod, rho, j_mg, i_g, m_p, i_p, s1_, s2_, s3_, zeta, b_theta, k_scale) = [
            v[k] for k in range(N_PARAMETERS)
        ]
        sqrt3 = math.sqrt(3.0)
        base = [_point(0.0, 0.0), _point(lb, 0.0), _point(lb / 2, lb * sqrt3 / 2)]
        deg = math.pi / 180.0
        plat = [_point(r_p * ca.cos(a * deg), r_p * ca.sin(a * deg)) for a in (a1, a2, a3)]
        area_moment = b * t**3 / 12.0
        k_s = k_scale * e_mod * area_moment * l1 / 3.0
        mu1 = rho * b * t
        s2 = 11.0 * l1**5 / 420.0
        return cls(
            base_joints_m=base,
            platform_joints_m=plat,
            platform_radius_m=r_p,
            l1_m=l1,
            l2_m=l2,
            section_thickness_m=t,
            area_moment_m4=area_moment,
            link_stiffness_nm3=k_s,
            tip_shape_m2=l1**2 / 3.0,
            mass_per_length_kg_m=mu1,
            shape_moment_s1=11.0 * l1**4 / 120.0,
            shape_moment_s2=s2,
            active_mass_kg=mu1 * l1,
            passive_mass_kg=mu1 * l2,
            hub_inertia_kg_m2=i_g**2 * j_mg,
            platform_mass_kg=m_p,
            platform_inertia_kg_m2=i_p,
            joint_friction_nm_s_per_rad=b_theta,
            curvature_damping=2.0 * zeta * (k_s * mu1 * s2) ** 0.5,
            epsilon=k_s**-0.5,
            sigma=[s1_, s2_, s3_],
            home_pose=np.array([lb / 2, lb / (2 * sqrt3), 0.0]) if isinstance(lb, float) else None,
        )

    def summary(self) -> dict[str, float]:
        """Derived values with units, for `pm3rrr model info` and reports (numeric plants only)."""
        return {
            "area_moment_m4": self.area_moment_m4,
            "link_stiffness_nm3": self.link_stiffness_nm3,
            "tip_shape_phi_l_m2": self.tip_shape_m2,
            "mass_per_length_kg_m": self.mass_per_length_kg_m,
            "active_link_mass_kg": self.active_mass_kg,
            "passive_link_mass_kg": self.passive_mass_kg,
            "hub_inertia_kg_m2": self.hub_inertia_kg_m2,
            "curvature_damping_n_m3_s": self.curvature_damping,
            "epsilon": self.epsilon,
            "epsilon_squared": self.epsilon**2,
        }
