"""A study's ``sweep:`` section turned into concrete studies, one per point (docs/sweeps.md).

:func:`load_sweep` reads a study file with a sweep and returns a :class:`SweepPlan`: the base
study, its points (each a full, validated :class:`~pm3rrr.study.definitions.study.Study`) and the variants to
run.  Every point is validated before anything runs; a point that is not a valid study stops
the sweep with the loader's message, the point and its values.  A run is keyed by
:func:`run_key`, the hash of everything the run's result depends on (the study restricted to
the run's variant), so a repeated sweep reuses the runs it finished, whatever their point number.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pm3rrr.study.definitions.study import Study, StudyError, load_yaml, parse_study
from pm3rrr.study.definitions.sweepspec import SweepSpec, axis_values, controller_names, nominal_value, set_value
from pm3rrr.study.systems.cache import source_hash


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: its number, the values set (field path -> value) and its study."""

    index: int
    values: dict[str, float]
    study: Study


@dataclass(frozen=True)
class PlannedRun:
    point: SweepPoint
    variant: str
    key: str


@dataclass
class SweepPlan:
    """What a sweep runs: the base study, its points, the variants; ``spec`` is the sweep section."""

    base: Study
    spec: SweepSpec
    study_file: str
    points: list[SweepPoint] = field(default_factory=list)
    variants: list[str] = field(default_factory=list)

    @property
    def fields(self) -> list[str]:
        return self.spec.field_paths()

    def runs(self) -> list[PlannedRun]:
        """Every (point, variant) of a grid or random sweep, point by point."""
        return [PlannedRun(p, v, run_key(p.study, v)) for p in self.points for v in self.variants]

    def definition(self) -> dict:
        """The sweep section as JSON data (the manifest records it)."""
        return self.spec.model_dump(mode="json", exclude_none=True)


def run_key(study: Study, variant: str) -> str:
    """SHA-256 of what one run's result depends on: the study with only ``variant`` among the
    controllers (name, description and comparisons left out; the limits kept, since a run that
    reaches one fails) and the model code (:func:`~pm3rrr.study.systems.cache.source_hash`: the
    code of the model layers, pm3rrr's and CasADi's versions), so a resumed sweep after an upgrade
    runs its points again instead of mixing old rows with new ones."""
    data = study.model_dump(mode="json", exclude={"name", "description", "comparisons"})
    data["controllers"] = [c for c in data["controllers"] if c["name"] == variant]
    payload = {"study": data, "model_code": source_hash()}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _draw(spec, nominal: dict[str, float], index: int) -> dict[str, float]:
    """Draw ``index`` of a random sweep: a generator seeded by (seed, index), so draw i does not
    depend on how many samples there are."""
    rng = np.random.default_rng([spec.seed, index])
    values = {}
    for path, dist in spec.fields.items():
        center = nominal[path] if dist.center is None else dist.center
        s = dist.spread * abs(center) if dist.relative else dist.spread
        if dist.distribution == "uniform":
            values[path] = center + s * rng.uniform(-1.0, 1.0)
        elif dist.distribution == "normal":
            values[path] = center + s * rng.standard_normal()
        else:
            values[path] = center * float(np.exp(s / abs(center) * rng.standard_normal())) if center else 0.0
    return values


def point_values(spec: SweepSpec, base_data: dict) -> list[dict[str, float]]:
    """The field values of every point of a grid or random sweep, in order."""
    if spec.grid is not None:
        axes = [axis_values(a) for a in spec.grid.values()]
        return [dict(zip(spec.grid, combo)) for combo in itertools.product(*axes)]
    if spec.random is not None:
        nominal = {p: nominal_value(base_data, p) for p in spec.random.fields}
        return [_draw(spec.random, nominal, i) for i in range(spec.random.samples)]
    return []


def _describe(values: dict[str, float]) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in values.items())


#: what the trajectory's reachability depends on: the kinematics (geometry), the move, the limit
PATH_FIELDS = (
    "plant.base_side_m",
    "plant.platform_radius_m",
    "plant.platform_joint_angles_deg",
    "plant.active_length_m",
    "plant.passive_length_m",
    "plant.working_mode",
    "trajectory.",
    "condition_limit",
)


def touches_path(path: str) -> bool:
    """Whether a swept field can change the trajectory check (else the base study's check holds)."""
    return path.startswith(PATH_FIELDS)


def point_study(base: Study, spec: SweepSpec, values: dict[str, float], path: Path | str, index: int) -> Study:
    """The base study with ``values`` set (and, for ``controller_model: nominal``, each controller's
    model pinned to the base plant's values of the swept plant fields); validated like a study file."""
    data = base.model_dump(mode="json")
    if spec.controller_model == "nominal":
        for p in values:
            if p.startswith("plant."):
                name = p.split(".", 1)[1]
                for c in data["controllers"]:
                    c.setdefault("model_mismatch", {}).setdefault(name, nominal_value(data, p))
    for p, v in values.items():
        set_value(data, p, v)
    data["name"] = base.name
    try:
        return parse_study(data, path, check_path=any(touches_path(p) for p in values))
    except StudyError as exc:
        detail = str(exc).split("\n", 1)[-1] if "\n" in str(exc) else str(exc)
        raise StudyError(
            f"{path}: sweep point {index} ({_describe(values)}) is not a valid study:\n{detail}\n"
            f"  Fix: change the range of {', '.join(spec.section(p) for p in values)} so every "
            "point is a valid study"
        ) from None


PROGRESS_EVERY = 200  # points between two progress calls while planning


def plan_sweep(
    base: Study, path: Path | str = "<study>", progress: Callable[[int, int], None] | None = None
) -> SweepPlan:
    """Expand the base study's sweep into validated points; raises StudyError naming the point.

    ``progress(points_done, points_total)`` is called every :data:`PROGRESS_EVERY` points (planning
    costs 0.2-1.3 ms a point; the point count is bounded by ``sweep.max_runs``, checked on loading)."""
    if base.sweep is None:
        raise StudyError(
            f"{path}: has no sweep section. Fix: add `sweep:` with grid, random or margin "
            "(see docs/sweeps.md), or run it with `pm3rrr run`"
        )
    spec = base.sweep
    data = base.model_dump(mode="json")
    plan = SweepPlan(base, spec, str(path), variants=list(spec.variants or controller_names(data)))
    values = point_values(spec, data)
    for i, point in enumerate(values):
        plan.points.append(SweepPoint(i, point, point_study(base, spec, point, path, i)))
        if progress and (i + 1) % PROGRESS_EVERY == 0:
            progress(i + 1, len(values))
    if progress:
        progress(len(values), len(values))
    return plan


def load_sweep(path: Path | str, progress: Callable[[int, int], None] | None = None) -> SweepPlan:
    """Read a study file with a ``sweep:`` section and expand it (every point validated)."""
    return plan_sweep(parse_study(load_yaml(path), path), path, progress)
