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
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    Field,
    ValidationError,
    create_model,
    field_serializer,
    model_serializer,
    model_validator,
)
from pydantic_core import PydanticCustomError

from pm3rrr.study.model.modes import MAX_MODES_PER_LINK
from pm3rrr.study.model.parameters import STRUCTURE_FIELDS, PlantParameters, Source, unit_field
from pm3rrr.study.model.record import STRICT_NUMBER, StudyRecord
from pm3rrr.study.model.workspace import DEFAULT_CONDITION_LIMIT, POSE_UNITS, Move, Pose

from .implementation import Discretization, ImplementationSpec
from .studyfile import StudyFileError, read_study_data, short_repr
from .sweepspec import SweepSpec, check_sweep
from .tunespec import TuneSpec, check_tune

if TYPE_CHECKING:  # CasADi and scipy: loaded where a study is built or checked, not to read it
    from pm3rrr.study.model.trajectory import Trajectory
    from pm3rrr.study.systems.solver import SolverLimits

NAME_PATTERN = r"^[A-Za-z0-9_\-]+$"
MAX_NAME_LENGTH = 64  # names become file and folder names
MIN_WINDOW_SAMPLES = 10  # output samples in [0, t_d] needed for meaningful metrics
MAX_PLANT_VARIANTS = 12  # plants of one fidelity study (each runs every controller)


def _rule(field: str, problem: str, fix: str) -> PydanticCustomError:
    """A cross-field rule broken: the message names the field, the problem and the fix."""
    return PydanticCustomError(
        "study_rule", "{field}: {problem}. Fix: {fix}", {"field": field, "problem": problem, "fix": fix}
    )


Vec3 = tuple[float, float, float]
MAX_DURATION_S = 1e4
MAX_GAIN = 1e12


class Poly9TrajectorySpec(StudyRecord):
    """Rest-to-rest 9th-order polynomial move (paper eq. 71)."""

    kind: Literal["poly9"] = "poly9"
    start: Pose = unit_field((0.1875, 0.1875 / math.sqrt(3), 0.0), "start pose (x m, y m, phi rad)", POSE_UNITS)
    displacement: Move = unit_field((0.030, 0.0, 0.0), "move (dx m, dy m, dphi rad); paper A0 = 30 mm", POSE_UNITS)
    duration_s: float = unit_field(0.06, "move time t_d [s]", "s", gt=0, le=MAX_DURATION_S)

    def build(self) -> Trajectory:
        from pm3rrr.study.model.trajectory import Trajectory

        return Trajectory(self.start, self.displacement, self.duration_s)


class HoldTrajectorySpec(StudyRecord):
    """Hold a constant pose; ``duration_s`` is the metrics window."""

    kind: Literal["hold"]
    pose: Pose = unit_field(..., "held pose (x m, y m, phi rad)", POSE_UNITS)
    duration_s: float = unit_field(0.06, "metrics window t_d [s]", "s", gt=0, le=MAX_DURATION_S)

    def build(self) -> Trajectory:
        from pm3rrr.study.model.trajectory import Trajectory

        return Trajectory(self.pose, (0.0, 0.0, 0.0), self.duration_s)


TrajectorySpec = Annotated[Poly9TrajectorySpec | HoldTrajectorySpec, Field(discriminator="kind")]


class SimulationSpec(StudyRecord):
    t_stop_s: float = Field(0.10, gt=0, description="horizon [s]; must cover the move")
    output_step_s: float = Field(
        1e-4, gt=0, description="output sample step [s]; divides t_stop_s and trajectory.duration_s"
    )
    method: Literal["radau5", "Radau", "BDF", "LSODA"] = Field(
        "radau5",
        description=(
            "integrator: radau5 = adaptive Radau IIA in compiled C on the compiled loop (scipy's Radau, the same "
            "algorithm, where the loop is not compiled); Radau, BDF, LSODA = scipy's, stepped from Python (the "
            "reference methods)"
        ),
    )
    rtol: float = Field(1e-6, gt=0, lt=1)
    atol_scale: float = Field(1e-6, gt=0, description="atol of each state = atol_scale x its typical size")


class LimitsSpec(StudyRecord):
    """Bounds on the work one run may do (docs/limits.md); raise them for bigger studies."""

    max_output_samples: int = Field(
        200_000, gt=0, description="output samples per variant (t_stop_s / output_step_s + 1), checked before solving"
    )
    max_solver_steps: int = Field(200_000, gt=0, description="integrator steps per variant")
    max_wall_time_s: float = Field(600.0, gt=0, description="wall-clock time of one variant's solve [s]")

    def solver_limits(self) -> SolverLimits:
        """The per-variant limits on solver steps and wall time [s], named as in the study file."""
        from pm3rrr.study.systems.solver import SolverLimits

        return SolverLimits(
            self.max_solver_steps, self.max_wall_time_s, "limits.max_solver_steps", "limits.max_wall_time_s"
        )


class Gains(StudyRecord):
    """Controller gains (paper section 8)."""

    # the fast-control gains act on the scaled fast subsystem (paper eq. 11): dimensionless
    c1: float = unit_field(50.0, "backstepping gain c1 [1/s]", "1/s", gt=0, le=MAX_GAIN)
    c2: float = unit_field(50.0, "backstepping gain c2 [1/s]", "1/s", gt=0, le=MAX_GAIN)
    k_f: float = unit_field(60.0, "sliding surface gain K_f", "1", gt=0, le=MAX_GAIN)
    h_p: float = unit_field(40.0, "observer gain H_p", "1", gt=0, le=MAX_GAIN)
    h_v: float = unit_field(400.0, "observer gain H_v", "1", gt=0, le=MAX_GAIN)
    eps1: float = unit_field(1e-3, "observer small parameter epsilon_1", "1", gt=0, le=MAX_GAIN)
    delta1: float = unit_field(1e-3, "switching gain Delta_1", "1", ge=0, le=MAX_GAIN)
    delta2: float = unit_field(0.05, "boundary layer Delta_2 of sat()", "1", gt=0, le=MAX_GAIN)


def _plant_field(name: str) -> Any:
    """The type of plant parameter ``name`` with its bounds (e.g. ``Annotated[float, Gt(0)]``)."""
    info = PlantParameters.model_fields[name]
    return Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation


PLANT_FIELDS = tuple(n for n in PlantParameters.model_fields if n != "sources" and n not in STRUCTURE_FIELDS)

#: ``{value, source, note}`` record of each plant parameter, with that parameter's type and bounds.
PLANT_RECORDS: dict[str, type[BaseModel]] = {
    name: create_model(
        f"{name}_record",
        __base__=StudyRecord,
        __doc__=f"{name} with its provenance",
        value=(_plant_field(name), Field(description=PlantParameters.model_fields[name].description)),
        source=(Source, Field("user", description="paper, assumed (not published) or user")),
        note=(str, ""),
    )
    for name in PLANT_FIELDS
}


class _Mismatch(StudyRecord):
    """Mapping access so ``plant.scaled(**mismatch)`` and ``if mismatch`` keep working."""

    def given(self) -> dict[str, Any]:
        return self.model_dump(exclude_none=True)

    def keys(self):
        return self.given().keys()

    def __getitem__(self, key: str) -> Any:
        return self.given()[key]

    def __bool__(self) -> bool:
        return bool(self.given())


#: Plant parameters a controller's model may use instead of the plant's (same names, same bounds).
PlantMismatch = create_model(  # type: ignore[call-overload]  # fields built from PlantParameters
    "PlantMismatch",
    __base__=_Mismatch,
    __doc__="plant parameters the controller's model uses instead",
    **{
        name: (_plant_field(name) | None, Field(None, description=PlantParameters.model_fields[name].description))
        for name in PLANT_FIELDS
    },
)

#: Settings of ControllerSpec / Gains that only the fast control (kinds sp and im) reads.
FAST_ONLY_SETTINGS = (
    "observer",
    "switching",
    "stiffness_cancelling",
    "epsilon_sq_scale",
    "observer_discretization",
    "kalman_process_noise",
)
#: the Kalman observer's process noise q when a variant does not give one (docs/controllers.md): on
#: configs/digital.yaml's board, a filter about as fast as im_4k's observer
DEFAULT_KALMAN_PROCESS_NOISE = 4.0e4
FAST_ONLY_GAINS = ("k_f", "h_p", "h_v", "eps1", "delta1", "delta2")


class ControllerSpec(StudyRecord):
    """One controller variant and its ablations (SPEC 4)."""

    name: str = Field(pattern=NAME_PATTERN, max_length=MAX_NAME_LENGTH)
    kind: Literal["bs", "sp", "im"]
    label: str = ""
    reproduction: bool = Field(True, description="part of the paper's reproduction (false: our addition)")
    gains: Gains = Gains()
    observer: bool = Field(True, description="false: X_f2 from the plant's true mdot")
    switching: Literal["sat", "sign"] = "sat"
    stiffness_cancelling: bool = Field(True, description="keep the (J22)0 k~ X^f1 term of tau_f")
    epsilon_sq_scale: float = unit_field(1.0, "epsilon^2 = scale / k_s", "1", gt=0, le=1e6)
    observer_discretization: Discretization | None = Field(
        None,
        description="on a board (implementation:): this variant's observer discretization "
        "(default: implementation.observer_discretization)",
    )
    kalman_process_noise: float | None = unit_field(
        None,
        "observer_discretization kalman: spectral density q of the white rate of change of X_f2 the "
        f"filter's model assumes (absent: {DEFAULT_KALMAN_PROCESS_NOISE:g}); larger: a faster, noisier filter",
        "N.m/s3",
        gt=0,
        le=1e12,
    )
    model_mismatch: PlantMismatch = Field(
        default_factory=PlantMismatch, description="plant parameters the controller's model uses instead"
    )

    @property
    def process_noise(self) -> float:
        """q of the Kalman observer [N m / s^3] (:data:`DEFAULT_KALMAN_PROCESS_NOISE` when not given)."""
        return DEFAULT_KALMAN_PROCESS_NOISE if self.kalman_process_noise is None else self.kalman_process_noise

    @field_serializer("model_mismatch")
    def _only_given(self, mismatch: _Mismatch) -> dict[str, Any]:
        return mismatch.given()

    @model_serializer(mode="wrap")
    def _without_unused_settings(self, handler) -> dict[str, Any]:
        """kind bs: the dump leaves out the settings bs does not read, so it loads back."""
        data = handler(self)
        if self.kind == "bs" and isinstance(data, dict):
            for key in FAST_ONLY_SETTINGS:
                data.pop(key, None)
            if isinstance(data.get("gains"), dict):
                data["gains"] = {k: v for k, v in data["gains"].items() if k not in FAST_ONLY_GAINS}
        return data

    @model_validator(mode="after")
    def _settings_apply_to_kind(self) -> ControllerSpec:
        if self.kind != "bs":
            return self
        unused = [s for s in FAST_ONLY_SETTINGS if s in self.model_fields_set]
        unused += [f"gains.{g}" for g in FAST_ONLY_GAINS if g in self.gains.model_fields_set]
        if unused:
            raise PydanticCustomError(
                "not_for_kind",
                "{unused} {verb} not apply to kind bs (rigid backstepping has no fast control, "
                "observer or epsilon^2 term). Fix: remove {unused}, or use kind sp or im",
                {"unused": ", ".join(unused), "verb": "does" if len(unused) == 1 else "do"},
            )
        return self

    def controller_plant(self, plant: PlantParameters) -> PlantParameters:
        return plant.scaled(**self.model_mismatch.given()) if self.model_mismatch else plant


class ComparisonSpec(StudyRecord):
    """Report how much ``better`` reduces each metric relative to ``baseline``."""

    better: str
    baseline: str


class PlantVariantSpec(StudyRecord):
    """A plant structure to run every controller on (`pm3rrr fidelity`, docs/fidelity.md)."""

    name: str = Field(pattern=NAME_PATTERN, max_length=MAX_NAME_LENGTH, description="names the results subfolder")
    label: str = ""
    modes_per_link: int = Field(1, ge=1, le=MAX_MODES_PER_LINK, description="assumed modes per active link")
    foreshortening: bool = Field(False, description="the links' second-order axial shortening at the elbow")


def _default_controllers() -> list[ControllerSpec]:
    return [
        ControllerSpec(name="bs", kind="bs", label="backstepping (rigid model)"),
        ControllerSpec(name="sp", kind="sp", label="singular perturbation (p = 0)"),
        ControllerSpec(name="im", kind="im", label="integral manifold (p = 2)"),
    ]


class Study(StudyRecord):
    name: str = Field(pattern=NAME_PATTERN, max_length=MAX_NAME_LENGTH)
    description: str = ""
    plant: PlantParameters = PlantParameters()
    trajectory: TrajectorySpec = Poly9TrajectorySpec()
    simulation: SimulationSpec = SimulationSpec()
    controllers: list[ControllerSpec] = Field(default_factory=_default_controllers, min_length=1)
    comparisons: list[ComparisonSpec] = Field(default_factory=list)
    condition_limit: float = Field(
        DEFAULT_CONDITION_LIMIT, gt=1, description="largest acceptable cond(dtheta/deta) along the trajectory"
    )
    limits: LimitsSpec = Field(default_factory=LimitsSpec, description="bounds on the work of one run")
    sweep: SweepSpec | None = Field(
        None,
        exclude=True,
        description="`pm3rrr sweep`: the fields to vary (docs/sweeps.md); `pm3rrr run` runs the study as written",
    )
    tune: TuneSpec | None = Field(None, exclude=True, description="`pm3rrr tune`: gains to tune (docs/tuning.md)")
    plants: list[PlantVariantSpec] = Field(
        default_factory=list,
        max_length=MAX_PLANT_VARIANTS,
        description="plant structures `pm3rrr fidelity` runs every controller on (empty: the plant above alone)",
    )
    implementation: ImplementationSpec | None = Field(
        None,
        description="the controllers on a controller board: sampled, delayed, quantized, noisy, saturated "
        "(docs/board.md); absent: continuous time with perfect sensors (the paper's setting)",
    )

    @model_validator(mode="after")
    def _names_are_consistent(self) -> Study:
        names = [c.name for c in self.controllers]
        for field, given in (("controllers", names), ("plants", [p.name for p in self.plants])):
            dup = {n for n in given if given.count(n) > 1}
            if dup:
                raise _rule(field, f"names must be unique; repeated: {sorted(dup)}", "rename the copies")
        for i, plant in enumerate(self.plants):  # each plant runs as the study "<name>_<plant>"
            if len(self.name) + 1 + len(plant.name) > MAX_NAME_LENGTH:
                raise _rule(
                    f"plants.{i}.name",
                    f"'{self.name}_{plant.name}' (the study on this plant) is longer than {MAX_NAME_LENGTH} characters",
                    "use a shorter plant or study name",
                )
        for i, comp in enumerate(self.comparisons):
            for side in ("better", "baseline"):
                if getattr(comp, side) not in names:
                    raise _rule(
                        f"comparisons.{i}.{side}", f"{getattr(comp, side)!r} is not a controller", f"use one of {names}"
                    )
        for i, c in enumerate(self.controllers):
            if c.model_mismatch:
                try:
                    c.controller_plant(self.plant)
                except ValidationError as exc:
                    raise _rule(
                        f"controllers.{i}.model_mismatch",
                        f"not a valid set of plant parameters: {exc.errors()[0]['msg']}",
                        "change the mismatched values",
                    ) from None
        self._check_output_grid()
        self._check_implementation()
        return self

    @model_validator(mode="after")
    def _sweep_fits_study(self) -> Study:
        problem = check_sweep(self.sweep, self.model_dump(mode="json")) if self.sweep is not None else None
        if problem:
            raise _rule(*problem)
        return self

    @model_validator(mode="after")
    def _tune_fits_study(self) -> Study:
        problem = check_tune(self.tune, self.model_dump(mode="json"), Gains) if self.tune is not None else None
        if problem:
            raise _rule(*problem)
        return self

    def _check_output_grid(self) -> None:
        """The output grid is small enough, covers the move and lands on t_d and t_stop (before solving)."""
        sim, t_d = self.simulation, self.trajectory.duration_s
        samples = sim.t_stop_s / sim.output_step_s + 1
        if samples > self.limits.max_output_samples:
            raise _rule(
                "simulation.output_step_s",
                f"t_stop_s / output_step_s + 1 = {samples:.4g} output samples "
                f"per variant exceed limits.max_output_samples = {self.limits.max_output_samples}",
                "use a larger output_step_s or a shorter t_stop_s, or raise limits.max_output_samples",
            )
        if sim.t_stop_s < t_d:
            raise _rule(
                "simulation.t_stop_s",
                f"{sim.t_stop_s:g} s is shorter than trajectory.duration_s = {t_d:g} s",
                "make t_stop_s at least the move time",
            )
        if t_d / sim.output_step_s < MIN_WINDOW_SAMPLES:
            raise _rule(
                "trajectory.duration_s",
                f"{t_d:g} s holds fewer than {MIN_WINDOW_SAMPLES} output steps "
                f"of {sim.output_step_s:g} s, too few for the metrics",
                f"use a duration of at least {MIN_WINDOW_SAMPLES} x simulation.output_step_s",
            )
        for field, span in (("trajectory.duration_s", t_d), ("simulation.t_stop_s", sim.t_stop_s)):
            steps = span / sim.output_step_s
            if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
                raise _rule(
                    "simulation.output_step_s",
                    f"{sim.output_step_s:g} s does not divide {field} = {span:g} s ({steps:.6g} steps)",
                    f"choose an output step that divides {field}",
                )

    def _check_implementation(self) -> None:
        """Per-variant board settings need a board; the sample instants fit the solver's step limit."""
        board = self.implementation
        for i, c in enumerate(self.controllers):
            if c.observer_discretization is not None and board is None:
                raise _rule(
                    f"controllers.{i}.observer_discretization",
                    "applies to a controller on a board, and the study has no implementation: section",
                    "add an implementation: section (docs/board.md) or remove observer_discretization",
                )
        for i, c in enumerate(self.controllers):
            kalman = board is not None and c.kind != "bs" and self.discretization(c) == "kalman"
            if c.kalman_process_noise is not None and not kalman:
                raise _rule(
                    f"controllers.{i}.kalman_process_noise",
                    "is read only by a variant whose observer_discretization is kalman (on a board)",
                    "set observer_discretization: kalman, or remove kalman_process_noise",
                )
            if kalman and board is not None and c.observer and not board.measurement_variance_per_m2() > 0:
                raise _rule(
                    f"controllers.{i}.observer_discretization",
                    "kalman designs its gain for the gauges' noise, and this board's gauges have neither "
                    "noise_rms_per_m nor an ADC (a noiseless measurement gives no Kalman gain)",
                    "give implementation.gauges.noise_rms_per_m > 0 or adc_bits, or use zoh or tustin",
                )
        if board is None:
            return
        samples = board.samples_in(self.simulation.t_stop_s)
        if samples > self.limits.max_solver_steps:  # every instant ends a step
            raise _rule(
                "implementation.sample_rate_hz",
                f"{board.sample_rate_hz:g} Hz gives {samples} sample instants in t_stop_s = "
                f"{self.simulation.t_stop_s:g} s, more than limits.max_solver_steps = {self.limits.max_solver_steps} "
                "(each instant ends a solver step)",
                "use a lower rate or a shorter t_stop_s, or raise limits.max_solver_steps",
            )

    def discretization(self, spec: ControllerSpec) -> str:
        """How ``spec``'s observer is discretized on this study's board."""
        assert self.implementation is not None, "a discretization exists on a board only"
        return spec.observer_discretization or self.implementation.observer_discretization

    def controller(self, name: str) -> ControllerSpec:
        for c in self.controllers:
            if c.name == name:
                return c
        raise KeyError(f"no controller named {name!r}; known: {[c.name for c in self.controllers]}")

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the study (what the results depend on; the limits do not)."""
        data = self.model_dump(mode="json", exclude={"limits"})
        # options added later leave the hash of a study that does not use them as it was
        for option in ("plants", "implementation"):
            if not data[option]:
                del data[option]
        for controller in data["controllers"]:
            for option in ("observer_discretization", "kalman_process_noise"):
                if controller.get(option, 0) is None:
                    del controller[option]
        for field in STRUCTURE_FIELDS:
            if data["plant"][field] == PlantParameters.model_fields[field].default:
                del data["plant"][field]
        text = json.dumps(data, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()

    def output_times(self) -> np.ndarray:
        """The output grid 0, h, 2h, ... t_stop [s] (its size is checked at validation)."""
        n = int(round(self.simulation.t_stop_s / self.simulation.output_step_s))
        return np.linspace(0.0, n * self.simulation.output_step_s, n + 1)


class StudyError(ValueError):
    """A study file that cannot be used; the message names file, field and fix."""


_FIXES = {
    "extra_forbidden": "remove the key or check its spelling",
    "missing": "add the field",
    "float_parsing": "write a number",
    "float_type": "write a single number",
    "int_parsing": "write a whole number",
    "literal_error": "use one of the allowed values",
    "union_tag_invalid": "use one of the allowed kinds",
    "string_too_long": "use a shorter name",
    "string_pattern_mismatch": "use letters, digits, _ and - only",
    "too_short": "give the number of entries asked for",
    "too_long": "give the number of entries asked for",
    "tuple_type": "write a list of numbers, e.g. [0.1, 0.2, 0.0]",
    "list_type": "write a list",
    "model_type": "write a mapping (key: value)",
    "model_attributes_type": "write a mapping (key: value)",
    "dict_type": "write a mapping (key: value)",
}
_SELF_EXPLAINED = ("study_rule", "not_for_kind")  # the message already names the field and the fix


#: a bound broken: the fix states the bound itself (``ge=2`` is "at least 2", not "not negative")
_BOUND_FIXES = {
    "greater_than": ("gt", "use a value above {}", "use a positive value"),
    "greater_than_equal": ("ge", "use a value of at least {}", "use a value that is not negative"),
    "less_than": ("lt", "use a value below {}", "use a negative value"),
    "less_than_equal": ("le", "use a value of at most {}", "use a value that is not positive"),
}


def _fix_of(err: Mapping[str, Any]) -> str:
    if err["type"] in _BOUND_FIXES:
        key, text, at_zero = _BOUND_FIXES[err["type"]]
        bound = err.get("ctx", {}).get(key)
        if isinstance(bound, (int, float)):
            return at_zero if bound == 0 else text.format(f"{bound:g}")
    return _FIXES.get(err["type"], "see `pm3rrr schema` for the allowed form")


def _format_error(err: Mapping[str, Any], prefix: tuple = ()) -> str:
    inner = (err["ctx"]["field"],) if err["type"] == STRICT_NUMBER else ()
    field = ".".join(str(p) for p in (*prefix, *err["loc"], *inner)) or "(top level)"
    if err["type"] == STRICT_NUMBER:
        return f"  {field}: {err['msg']}."
    if err["type"] in _SELF_EXPLAINED:
        return f"  {err['msg']}." if not err["loc"] else f"  {field}: {err['msg']}."
    fix = _fix_of(err)
    shown = err["type"] != "missing" and not isinstance(err["input"], dict)
    got = f" (got {short_repr(err['input'])})" if shown else ""
    return f"  {field}: {err['msg']}{got}. Fix: {fix}."


def _format_validation(path: Path, exc: ValidationError, prefix: tuple = ()) -> str:
    lines = [f"{path}: invalid study definition"]
    lines += [_format_error(err, prefix) for err in exc.errors()]
    return "\n".join(lines)


def _check_plant_records(data: dict, path: Path) -> None:
    """Each ``{value, source, note}`` record under ``plant`` is checked with its own path in errors."""
    plant = data.get("plant")
    if not isinstance(plant, dict):
        return
    for name, item in plant.items():
        if isinstance(item, dict) and name in PLANT_RECORDS:
            try:
                PLANT_RECORDS[name].model_validate(item)
            except ValidationError as exc:
                raise StudyError(_format_validation(path, exc, ("plant", name))) from None


def parse_study(data: Any, path: Path | str = "<study>", check_path: bool = True) -> Study:
    """Validate a mapping as a study; raises :class:`StudyError`.

    ``check_path=False`` skips the reachability check of the trajectory (a sweep point whose
    geometry, move and condition limit are the base study's, which was checked)."""
    path = Path(path)
    if not isinstance(data, dict):
        raise StudyError(
            f"{path}: a study file must be a YAML mapping (key: value), not "
            f"{type(data).__name__}. Fix: start with `name: my_study`, see configs/paper.yaml"
        )
    _check_plant_records(data, path)
    try:
        study = Study.model_validate(data)
    except ValidationError as exc:
        raise StudyError(_format_validation(path, exc)) from None
    from .pathcheck import PathError, check_trajectory_reachable  # the kinematics (CasADi), when checking

    try:
        if check_path:
            check_trajectory_reachable(study)
    except PathError as exc:
        raise StudyError(f"{path}: trajectory: {exc}") from None
    return study


def load_yaml(path: Path | str) -> Any:
    """The checked YAML data of a study file (size, encoding, duplicate keys, finite numbers)."""
    try:
        return read_study_data(path)
    except StudyFileError as exc:
        raise StudyError(str(exc)) from None


def load_study(path: Path | str) -> Study:
    """Read and validate a study file."""
    return parse_study(load_yaml(path), path)
