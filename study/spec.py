"""Typed study definitions, loaded from YAML (unknown keys are rejected).

A study names a plant, a trajectory, the solver settings, the controller
variants with their gains and ablations, and the comparisons to report.
:func:`load_study` turns a file into a :class:`Study` or raises a
:class:`StudyError` whose message names the file, the field and the fix.
"""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .kinematics import Kinematics, KinematicsError, DEFAULT_CONDITION_LIMIT
from .parameters import PlantParameters, Sourced
from .trajectory import Trajectory

_STRICT = ConfigDict(extra="forbid")
Vec3 = tuple[float, float, float]


class Poly9TrajectorySpec(BaseModel):
    """Rest-to-rest 9th-order polynomial move (paper eq. 71)."""

    model_config = _STRICT
    kind: Literal["poly9"] = "poly9"
    start: Vec3 = Field((0.1875, 0.1875 / math.sqrt(3), 0.0), description="start pose (x m, y m, phi rad)")
    displacement: Vec3 = Field((0.030, 0.0, 0.0), description="move (dx m, dy m, dphi rad); paper A0 = 30 mm")
    duration_s: float = Field(0.06, gt=0, description="move time t_d [s]")

    def build(self) -> Trajectory:
        return Trajectory(self.start, self.displacement, self.duration_s)


class HoldTrajectorySpec(BaseModel):
    """Hold a constant pose; ``duration_s`` is the metrics window."""

    model_config = _STRICT
    kind: Literal["hold"]
    pose: Vec3 = Field(description="held pose (x m, y m, phi rad)")
    duration_s: float = Field(0.06, gt=0, description="metrics window t_d [s]")

    def build(self) -> Trajectory:
        return Trajectory(self.pose, (0.0, 0.0, 0.0), self.duration_s)


TrajectorySpec = Annotated[Poly9TrajectorySpec | HoldTrajectorySpec, Field(discriminator="kind")]


class SimulationSpec(BaseModel):
    model_config = _STRICT
    t_stop_s: float = Field(0.10, gt=0, description="horizon [s]; must cover the move")
    output_step_s: float = Field(1e-4, gt=0, description="output sample step [s]")
    method: Literal["Radau", "BDF", "LSODA"] = "Radau"
    rtol: float = Field(1e-6, gt=0, lt=1)
    atol_scale: float = Field(1e-6, gt=0, description="atol of each state = atol_scale x its typical size")


class Gains(BaseModel):
    """Controller gains (paper section 8)."""

    model_config = _STRICT
    c1: float = Field(50.0, gt=0, description="backstepping gain c1 [1/s]")
    c2: float = Field(50.0, gt=0, description="backstepping gain c2 [1/s]")
    k_f: float = Field(60.0, gt=0, description="sliding surface gain K_f")
    h_p: float = Field(40.0, gt=0, description="observer gain H_p")
    h_v: float = Field(400.0, gt=0, description="observer gain H_v")
    eps1: float = Field(1e-3, gt=0, description="observer small parameter epsilon_1")
    delta1: float = Field(1e-3, ge=0, description="switching gain Delta_1")
    delta2: float = Field(0.05, gt=0, description="boundary layer Delta_2 of sat()")


class ControllerSpec(BaseModel):
    """One controller variant and its ablations (SPEC 4)."""

    model_config = _STRICT
    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    kind: Literal["bs", "sp", "im"]
    label: str = ""
    reproduction: bool = Field(True, description="part of the paper's reproduction (false: our addition)")
    gains: Gains = Gains()
    observer: bool = Field(True, description="false: X_f2 from the plant's true mdot")
    switching: Literal["sat", "sign"] = "sat"
    stiffness_cancelling: bool = Field(True, description="keep the (J22)0 k~ X^f1 term of tau_f")
    epsilon_sq_scale: float = Field(1.0, gt=0, description="epsilon^2 = scale / k_s")
    model_mismatch: dict[str, Any] = Field(default_factory=dict,
                                           description="plant parameters the controller's model uses instead")

    def controller_plant(self, plant: PlantParameters) -> PlantParameters:
        return plant.scaled(**self.model_mismatch) if self.model_mismatch else plant


class ComparisonSpec(BaseModel):
    """Report how much ``better`` reduces each metric relative to ``baseline``."""

    model_config = _STRICT
    better: str
    baseline: str


def _default_controllers() -> list[ControllerSpec]:
    return [
        ControllerSpec(name="bs", kind="bs", label="backstepping (rigid model)"),
        ControllerSpec(name="sp", kind="sp", label="singular perturbation (p = 0)"),
        ControllerSpec(name="im", kind="im", label="integral manifold (p = 2)"),
    ]


class Study(BaseModel):
    model_config = _STRICT
    name: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    description: str = ""
    plant: PlantParameters = PlantParameters()
    trajectory: TrajectorySpec = Poly9TrajectorySpec()
    simulation: SimulationSpec = SimulationSpec()
    controllers: list[ControllerSpec] = Field(default_factory=_default_controllers, min_length=1)
    comparisons: list[ComparisonSpec] = Field(default_factory=list)
    condition_limit: float = Field(DEFAULT_CONDITION_LIMIT, gt=1,
                                   description="largest acceptable cond(dtheta/deta) along the trajectory")

    @model_validator(mode="after")
    def _names_are_consistent(self) -> "Study":
        names = [c.name for c in self.controllers]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"controller names must be unique; repeated: {sorted(dup)}")
        for i, comp in enumerate(self.comparisons):
            for side in ("better", "baseline"):
                if getattr(comp, side) not in names:
                    raise ValueError(f"comparisons[{i}].{side} = {getattr(comp, side)!r} is not a controller; "
                                     f"known: {names}")
        for c in self.controllers:
            if c.model_mismatch:
                try:
                    c.controller_plant(self.plant)
                except ValidationError as exc:
                    raise ValueError(f"controller {c.name!r}: model_mismatch is not a valid set of plant "
                                     f"parameters: {exc.errors()[0]['msg']}") from None
        if self.simulation.t_stop_s < self.trajectory.duration_s:
            raise ValueError("simulation.t_stop_s must be at least trajectory.duration_s")
        return self

    def controller(self, name: str) -> ControllerSpec:
        for c in self.controllers:
            if c.name == name:
                return c
        raise KeyError(f"no controller named {name!r}; known: {[c.name for c in self.controllers]}")

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the study (what the results depend on)."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def output_times(self) -> np.ndarray:
        n = int(round(self.simulation.t_stop_s / self.simulation.output_step_s))
        return np.linspace(0.0, n * self.simulation.output_step_s, n + 1)


class StudyError(ValueError):
    """A study file that cannot be used; the message names file, field and fix."""


_FIXES = {
    "extra_forbidden": "remove the key or check its spelling",
    "greater_than": "use a positive value",
    "greater_than_equal": "use a value that is not negative",
    "missing": "add the field",
    "float_parsing": "write a number",
    "int_parsing": "write a whole number",
    "literal_error": "use one of the allowed values",
    "union_tag_invalid": "use one of the allowed kinds",
}


def _format_validation(path: Path, exc: ValidationError) -> str:
    lines = [f"{path}: invalid study definition"]
    for err in exc.errors():
        field = ".".join(str(p) for p in err["loc"]) or "(top level)"
        fix = _FIXES.get(err["type"], "see `pm3rrr schema` for the allowed form")
        got = f" (got {err['input']!r})" if err["type"] != "missing" and not isinstance(err["input"], dict) else ""
        lines.append(f"  {field}: {err['msg']}{got}. Fix: {fix}.")
    return "\n".join(lines)


def check_trajectory_reachable(study: Study, path: Path | str = "<study>") -> None:
    """Every pose of the desired trajectory must be reachable and away from singularities."""
    kin = Kinematics(study.plant.derived(), condition_limit=study.condition_limit)
    traj = study.trajectory.build()
    times = np.linspace(0.0, study.trajectory.duration_s, 61)
    for t, pose in zip(times, traj.evaluate(times)[:, 0, :]):
        try:
            kin.check_pose(pose)
        except KinematicsError as exc:
            raise StudyError(f"{path}: trajectory: at t = {t:.4g} s the desired {exc}. "
                             "Fix: move the trajectory (start, displacement) inside the workspace "
                             "or change the plant geometry.") from None


def parse_study(data: Any, path: Path | str = "<study>") -> Study:
    """Validate a mapping as a study; raises :class:`StudyError`."""
    path = Path(path)
    if not isinstance(data, dict):
        raise StudyError(f"{path}: a study file must be a YAML mapping (key: value), not {type(data).__name__}")
    try:
        study = Study.model_validate(data)
    except ValidationError as exc:
        raise StudyError(_format_validation(path, exc)) from None
    check_trajectory_reachable(study, path)
    return study


def load_yaml(path: Path | str) -> Any:
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"{path}: no such file. Fix: give the path of a study YAML, e.g. configs/paper.yaml")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise StudyError(f"{path}: not valid YAML: {exc}") from None


def load_study(path: Path | str) -> Study:
    """Read and validate a study file."""
    return parse_study(load_yaml(path), path)


def study_json_schema() -> dict:
    """JSON Schema of a study file (for editors).

    Plant parameters may be plain values or ``{value, source, note}`` records
    (:class:`~pm3rrr.study.parameters.Sourced`); the schema says so.
    """
    schema = Study.model_json_schema()
    defs = schema["$defs"]
    defs["Sourced"] = Sourced.model_json_schema()
    for name, prop in defs["PlantParameters"]["properties"].items():
        if name != "sources":
            described = {k: prop.pop(k) for k in ("title", "description", "default") if k in prop}
            defs["PlantParameters"]["properties"][name] = {"anyOf": [prop, {"$ref": "#/$defs/Sourced"}],
                                                           **described}
    return schema
