"""Plant parameters of the planar 3RRR manipulator (SPEC section 1).

Each parameter may be written in YAML either as a plain number or as
``{value: ..., source: paper|assumed, note: ...}`` so that a study file states
where every number comes from.  Derived quantities (section moment I, link
stiffness k_s, tip shape value phi_l, reflected hub inertia J_h, epsilon) are
always computed here and never typed in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .modes import MAX_MODES_PER_LINK

Source = Literal["paper", "assumed", "user"]


class Sourced(BaseModel):
    """A number with its provenance."""

    model_config = ConfigDict(extra="forbid")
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


class PlantParameters(BaseModel):
    """Physical parameters, SI units (the suffix of each name gives the unit)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    base_side_m: float = Field(0.375, gt=0, description="side L_b of the base triangle A1A2A3")
    platform_radius_m: float = Field(0.065, gt=0, description="radius r_p of the platform joints C_i")
    platform_joint_angles_deg: tuple[float, float, float] = Field(
        (210.0, 330.0, 90.0), description="angles alpha_i of c_i in the platform frame"
    )
    active_length_m: float = Field(0.20, gt=0, description="active (flexible) link length l1")
    passive_length_m: float = Field(0.20, gt=0, description="passive (rigid) link length l2")
    section_height_m: float = Field(0.030, gt=0, description="link section height b (out of plane)")
    section_thickness_m: float = Field(0.005, gt=0, description="link thickness t (in-plane bending)")
    youngs_modulus_pa: float = Field(206e9, gt=0, description="Young's modulus E")
    density_kg_m3: float = Field(7850.0, gt=0, description="material density rho")
    motor_reducer_inertia_kg_m2: float = Field(2.841e-4, ge=0, description="J_mg, motor side")
    reduction_ratio: float = Field(20.0, gt=0, description="reducer ratio i_g")
    platform_mass_kg: float = Field(0.5, gt=0, description="platform mass m_p")
    platform_inertia_kg_m2: float = Field(6.25e-4, gt=0, description="platform centroidal inertia I_p")
    working_mode: tuple[int, int, int] = Field((1, 1, 1), description="elbow sign sigma_i per leg")
    structural_damping_ratio: float = Field(0.0, ge=0, description="zeta_s of each clamped link")
    joint_friction_nm_s_per_rad: float = Field(0.0, ge=0, description="viscous motor friction b_theta")
    stiffness_scale: float = Field(1.0, gt=0, description="multiplies k_s (rigid-limit studies)")
    # the plant's structure (not numbers of the parameter vector): the richer plant of docs/fidelity.md
    modes_per_link: int = Field(1, ge=1, le=MAX_MODES_PER_LINK, description="assumed modes per active link "
                                "(1: the paper's psi; more: a Rayleigh-Ritz polynomial basis, docs/model.md)")
    foreshortening: bool = Field(False, description="the active links' axial shortening at the elbow, "
                                 "1/2 int w'^2 ds, and its geometric stiffening, to second order")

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

    def derived(self) -> "DerivedPlant":
        return DerivedPlant.from_parameters(self)

    def to_vector(self) -> np.ndarray:
        """The parameters as one vector, in the order of :data:`VECTOR_FIELDS`."""
        out: list[float] = []
        for name, n in VECTOR_FIELDS:
            value = getattr(self, name)
            out += [float(v) for v in value] if n > 1 else [float(value)]
        return np.array(out)

    def scaled(self, **changes: Any) -> "PlantParameters":
        """A validated copy with some values changed (e.g. ``stiffness_scale=1e6``)."""
        return PlantParameters.model_validate({**self.model_dump(), **changes})


#: Fields that set the plant's structure (its state size and equations), not numbers of the vector.
STRUCTURE_FIELDS = ("modes_per_link", "foreshortening")

#: Order of the physical parameters in the vector form (CasADi functions and FMUs take it as input).
VECTOR_FIELDS: tuple[tuple[str, int], ...] = (
    ("base_side_m", 1), ("platform_radius_m", 1), ("platform_joint_angles_deg", 3),
    ("active_length_m", 1), ("passive_length_m", 1), ("section_height_m", 1), ("section_thickness_m", 1),
    ("youngs_modulus_pa", 1), ("density_kg_m3", 1), ("motor_reducer_inertia_kg_m2", 1), ("reduction_ratio", 1),
    ("platform_mass_kg", 1), ("platform_inertia_kg_m2", 1), ("working_mode", 3),
    ("structural_damping_ratio", 1), ("joint_friction_nm_s_per_rad", 1), ("stiffness_scale", 1),
)


def vector_names() -> list[str]:
    """Names of the entries of :meth:`PlantParameters.to_vector` (vector fields get 1-based suffixes)."""
    names = []
    for name, n in VECTOR_FIELDS:
        names += [name] if n == 1 else [f"{name}[{k + 1}]" for k in range(n)]
    return names


N_PARAMETERS = sum(n for _, n in VECTOR_FIELDS)


def _point(x, y):
    """A 2-vector: numpy for numbers, CasADi for expressions."""
    if isinstance(x, (int, float)) and isinstance(y, (int, float)):
        return np.array([float(x), float(y)])
    return ca.vertcat(x, y)


@dataclass(frozen=True)
class DerivedPlant:
    """Quantities computed from the plant parameters (SPEC 1 and 2.2).

    Every entry is a float, or a CasADi expression when built by
    :meth:`from_vector` from a symbolic parameter vector; the model builders
    accept both, so one implementation yields numeric models and functions with
    tunable parameters (FMUs).
    """

    base_joints_m: list  # three (2,) A_i
    platform_joints_m: list  # three (2,) c_i in the platform frame
    platform_radius_m: object
    l1_m: object
    l2_m: object
    section_thickness_m: object
    area_moment_m4: object  # I = b t^3 / 12
    link_stiffness_nm3: object  # k_s = E I l1 / 3
    tip_shape_m2: object  # phi_l = psi(l1) = l1^2 / 3 (tip deflection per unit root curvature)
    mass_per_length_kg_m: object  # mu1 = rho b t
    shape_moment_s1: object  # S1 = int s psi ds = 11 l1^4 / 120
    shape_moment_s2: object  # S2 = int psi^2 ds = 11 l1^5 / 420
    active_mass_kg: object
    passive_mass_kg: object
    hub_inertia_kg_m2: object  # J_h = i_g^2 J_mg (reflected to the reducer output)
    platform_mass_kg: object
    platform_inertia_kg_m2: object
    joint_friction_nm_s_per_rad: object
    curvature_damping: object  # c_s = 2 zeta_s sqrt(k_s mu1 S2)
    epsilon: object  # epsilon = 1/sqrt(k_s) (paper eq. 2, k_s in SI)
    sigma: list
    home_pose: object  # p0 = (L_b/2, L_b/(2 sqrt 3), 0)

    @classmethod
    def from_parameters(cls, p: PlantParameters) -> "DerivedPlant":
        return cls.from_vector(list(p.to_vector()))

    @classmethod
    def from_vector(cls, v) -> "DerivedPlant":
        """Build from the parameter vector (floats or CasADi scalars, order :data:`VECTOR_FIELDS`)."""
        (lb, r_p, a1, a2, a3, l1, l2, b, t, e_mod, rho, j_mg, i_g, m_p, i_p, s1_, s2_, s3_, zeta, b_theta,
         k_scale) = [v[k] for k in range(N_PARAMETERS)]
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
