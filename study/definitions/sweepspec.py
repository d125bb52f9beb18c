"""The ``sweep:`` section of a study file: what to vary, and how (docs/sweeps.md).

Three kinds, exactly one per sweep:

* ``grid``: the Cartesian product of a list of values per field (explicit, ``linspace`` or
  ``logspace``); the first field varies slowest;
* ``random``: ``samples`` draws with a ``seed`` and a distribution per field (uniform, normal,
  lognormal; the spread relative to the field's nominal value or absolute);
* ``margin``: per variant, the value of one field at which the closed loop stops meeting a
  criterion, found by bisection (:mod:`.margin`).

A *field* is a path to a numeric leaf of the study: ``plant.platform_mass_kg``,
``trajectory.displacement[0]``, ``controllers[im].gains.k_f``,
``controllers[im].model_mismatch.platform_mass_kg`` (a controller by name, a list entry by
index).  This module knows the grammar and how to read and set a path in a study's plain data
(``Study.model_dump(mode="json")``); :mod:`.sweep` turns the section into concrete studies.
It imports nothing of :mod:`.study` (which imports it).
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from pm3rrr.study.model.record import StudyRecord

MAX_RUNS = 10_000  # runs (points x variants) of one sweep, unless sweep.max_runs raises it
MAX_GRID_VALUES = 1_000  # values of one grid axis
#: runs of one sweep at most, whatever sweep.max_runs says: planning validates and keeps every point
#: (about 20 kB and 0.2-1.3 ms each), and the manifest lists every run
MAX_RUNS_CEILING = 100_000
#: a lognormal's sigma of ln(value) at most: exp(4 x 1.0) = 55 either way at four sigma (a spread of
#: 800 drew masses of 1e43 kg and 1e-209 kg)
MAX_LOG_SIGMA = 1.0
#: what near_continuous compares by default: the paper's four headline numbers (t_M, v_m, max |e_x|, max |v_x|)
NEAR_CONTINUOUS_METRICS = (
    "tracking_mean_translation_m",
    "elastic_mean_translation_m",
    "tracking_max_abs_x_m",
    "elastic_max_abs_x_m",
)
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[([^\[\]]+)\])?$")
PATH_EXAMPLES = (
    "plant.platform_mass_kg, trajectory.displacement[0], controllers[im].gains.k_f, "
    "controllers[im].model_mismatch.platform_mass_kg"
)


def _error(field: str, problem: str, fix: str) -> PydanticCustomError:
    return PydanticCustomError(
        "study_rule", "{field}: {problem}. Fix: {fix}", {"field": field, "problem": problem, "fix": fix}
    )


class Linspace(StudyRecord):
    """``num`` evenly spaced values from ``start`` to ``stop`` (both included)."""

    linspace: tuple[float, float, int] = Field(description="[start, stop, num]")


class Logspace(StudyRecord):
    """``num`` values from ``start`` to ``stop`` (both included, both > 0), evenly spaced on a log scale.

    The endpoints are the values themselves (numpy's geomspace), not exponents."""

    logspace: tuple[float, float, int] = Field(description="[start, stop, num], start and stop > 0")


GridAxis = list[float] | Linspace | Logspace


def axis_values(axis: GridAxis) -> list[float]:
    """The values of one grid axis, in order."""
    import numpy as np

    if isinstance(axis, Linspace):
        return [float(v) for v in np.linspace(*axis.linspace[:2], axis.linspace[2])]
    if isinstance(axis, Logspace):
        return [float(v) for v in np.geomspace(*axis.logspace[:2], axis.logspace[2])]
    return [float(v) for v in axis]


class Distribution(StudyRecord):
    """How one field is drawn: ``center`` (default: the field's nominal value) and ``spread``.

    The spread ``s`` is ``spread x |center|`` when ``relative`` (the default), else ``spread``:
    uniform draws from [center - s, center + s], normal from N(center, s^2), lognormal
    center x exp(N(0, (s / |center|)^2)) (so a relative spread is the sigma of ln(value))."""

    distribution: Literal["uniform", "normal", "lognormal"]
    spread: float = Field(gt=0, description="half-width (uniform) or standard deviation; see relative")
    relative: bool = Field(True, description="spread as a fraction of |center| (true) or in the field's unit")
    center: float | None = Field(None, description="the middle of the distribution (default: the nominal value)")


class RandomSpec(StudyRecord):
    samples: int = Field(gt=0, description="number of draws (each draws every field)")
    seed: int = Field(0, ge=0, le=2**63 - 1, description="seed; draw i depends only on the seed and i")
    fields: dict[str, Distribution] = Field(min_length=1, description="field path -> distribution")


#: criterion kinds renamed, with their new names (an old study file gets a message, not a guess)
RENAMED_CRITERIA = {"elastic_growth": "residual_to_move_peak"}
#: windows of ``window_growth`` after the move at least
MIN_WINDOWS = 3


class MarginCriterion(StudyRecord):
    """When a run counts as meeting the criterion (a failed solve never does; docs/sweeps.md)."""

    kind: Literal[
        "solver_fails", "tracking_error", "residual_to_move_peak", "linear_poles", "window_growth", "near_continuous"
    ] = Field(
        description="solver_fails: the run solves; tracking_error: max |e| over the run (translation "
        "direction x or y) stays at most threshold_m; residual_to_move_peak: the elastic displacement after the "
        "move stays at most growth_factor x its maximum during the move (a ratio of peaks, not a growth); "
        "linear_poles: the closed loop linearized at rest at the final pose has every pole in the left "
        "half-plane (largest real part < 0); window_growth: after the move, the envelope of the elastic "
        "translation |p - eta| in the last window of window_s is at most growth_factor x that of the first; "
        "near_continuous: each of `metrics` stays at most (1 + tolerance) x its value in the same variant's "
        "continuous run (the study without its implementation: section, run once per variant)"
    )
    threshold_m: float | None = Field(None, gt=0, description="tracking_error: the bound on max |e_x|, |e_y| [m]")
    growth_factor: float | None = Field(
        None,
        gt=0,
        description="residual_to_move_peak: allowed residual / move maximum (default 1.5); window_growth: "
        "allowed envelope of the last window / the first (default 1.0: no growth)",
    )
    window_s: float | None = Field(
        None, gt=0, description="window_growth: the window [s]; at least the period of the slowest elastic mode"
    )
    tolerance: float = Field(0.1, gt=0, le=100, description="near_continuous: the allowed relative increase")
    metrics: list[str] = Field(
        default_factory=lambda: list(NEAR_CONTINUOUS_METRICS),
        min_length=1,
        description="near_continuous: the runs.parquet metric columns compared with the continuous run",
    )
    floor_m: float = Field(
        1e-9, gt=0, description="window_growth: envelopes below this [m] count as at rest (the integration's noise)"
    )

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data):
        if isinstance(data, dict) and data.get("kind") in RENAMED_CRITERIA:
            new = RENAMED_CRITERIA[data["kind"]]
            raise _error(
                "kind",
                f"{data['kind']!r} was renamed {new!r} (it compares the residual with the move's peak; it does not "
                "measure a growth)",
                f"write kind: {new}, or use window_growth or linear_poles for a measure of stability",
            )
        return data

    @model_validator(mode="after")
    def _threshold_given(self) -> MarginCriterion:
        if self.kind == "tracking_error" and self.threshold_m is None:
            raise _error("threshold_m", "kind tracking_error needs a threshold", "add threshold_m, e.g. 1.0e-3")
        if self.kind == "window_growth" and self.window_s is None:
            raise _error(
                "window_s",
                "kind window_growth needs a window",
                "add window_s, at least one period of the slowest elastic mode (`pm3rrr analyze` gives them)",
            )
        return self

    def ratio(self) -> float:
        """The allowed ratio of growth_factor, with the kind's default."""
        if self.growth_factor is not None:
            return self.growth_factor
        return 1.0 if self.kind == "window_growth" else 1.5


class MarginSpec(StudyRecord):
    """Bisect ``field`` between ``passes_at`` (the criterion holds) and ``fails_at`` for each variant."""

    field: str = Field(description="the field searched, e.g. plant.stiffness_scale")
    passes_at: float = Field(description="a value where the criterion is expected to hold (e.g. 1.0)")
    fails_at: float = Field(description="a value where it is expected to fail (e.g. 0.05)")
    criterion: MarginCriterion
    scale: Literal["log", "linear"] = Field("log", description="bisect in log (geometric mean) or linear steps")
    tolerance: float = Field(0.02, gt=0, lt=1, description="stop when the bracket is this fraction of its ends")
    max_probes: int = Field(24, gt=2, le=200, description="runs per variant at most (two ends + bisection)")

    @model_validator(mode="after")
    def _bracket(self) -> MarginSpec:
        if self.passes_at == self.fails_at:
            raise _error("fails_at", "equals passes_at", "give two different ends of the search")
        if self.scale == "log" and (self.passes_at <= 0 or self.fails_at <= 0):
            raise _error("scale", "a log-scale search needs positive ends", "use positive ends or scale: linear")
        return self


class SweepSpec(StudyRecord):
    """What a sweep varies; exactly one of grid, random or margin."""

    grid: dict[str, GridAxis] | None = Field(
        None, description="field path -> values (list, linspace or logspace); the product of all"
    )
    random: RandomSpec | None = None
    margin: MarginSpec | None = None
    variants: list[str] | None = Field(None, min_length=1, description="controllers to run (default: all)")
    controller_model: Literal["follows_plant", "nominal"] = Field(
        "follows_plant",
        description="nominal: a swept plant.<name> leaves each controller's model at the "
        "study's value (model mismatch); follows_plant: the controllers' model sees the swept plant",
    )
    max_runs: int = Field(
        MAX_RUNS, gt=0, description="limit on points x variants", json_schema_extra={"maximum": MAX_RUNS_CEILING}
    )  # the validator says why

    @model_validator(mode="after")
    def _one_kind(self) -> SweepSpec:
        given = [k for k in ("grid", "random", "margin") if getattr(self, k) is not None]
        if len(given) != 1:
            raise _error(
                "sweep", f"gives {', '.join(given) or 'none'} of grid, random, margin", "give exactly one kind of sweep"
            )
        if self.grid is not None and not self.grid:
            raise _error(
                "sweep.grid",
                "names no field, so the sweep would run the base study alone",
                "give at least one field path with its values, e.g. plant.platform_mass_kg: [0.4, 0.6], "
                "or run the base study with `pm3rrr run`",
            )
        repeated = sorted({v for v in self.variants or [] if (self.variants or []).count(v) > 1})
        if repeated:
            raise _error(
                "sweep.variants",
                f"{', '.join(map(repr, repeated))} given more than once (every run would be stored and reported twice)",
                "name each variant once",
            )
        if self.max_runs > MAX_RUNS_CEILING:
            raise _error(
                "sweep.max_runs",
                f"{self.max_runs} is above the ceiling of {MAX_RUNS_CEILING} runs of one "
                "sweep (planning validates and keeps every point: about 20 kB and up to 1.3 ms each)",
                f"split the sweep into several of at most {MAX_RUNS_CEILING} runs",
            )
        for path, axis in (self.grid or {}).items():
            check_axis(path, axis)
        return self

    @property
    def kind(self) -> str:
        return next(k for k in ("grid", "random", "margin") if getattr(self, k) is not None)

    def field_paths(self) -> list[str]:
        """The fields this sweep sets, in their order in the file."""
        if self.grid is not None:
            return list(self.grid)
        if self.random is not None:
            return list(self.random.fields)
        assert self.margin is not None, "a sweep is a grid, a random sample or a margin"
        return [self.margin.field]

    def section(self, path: str) -> str:
        """Where ``path`` is given in the study file (for messages)."""
        return {"grid": f"sweep.grid.{path}", "random": f"sweep.random.fields.{path}", "margin": "sweep.margin.field"}[
            self.kind
        ]


def check_axis(path: str, axis: GridAxis) -> None:
    where = f"sweep.grid.{path}"
    if isinstance(axis, (Linspace, Logspace)):
        start, stop, num = axis.linspace if isinstance(axis, Linspace) else axis.logspace
        if not 1 <= num <= MAX_GRID_VALUES:
            raise _error(where, f"num = {num} values", f"use between 1 and {MAX_GRID_VALUES} values")
        if isinstance(axis, Logspace) and (start <= 0 or stop <= 0):
            raise _error(where, "logspace needs positive start and stop", "use linspace, or positive ends")
    else:
        if not 1 <= len(axis) <= MAX_GRID_VALUES:
            raise _error(where, f"{len(axis)} values", f"give between 1 and {MAX_GRID_VALUES} values")
    if not all(math.isfinite(v) for v in axis_values(axis)):
        raise _error(where, "a value is not finite", "give finite numbers")


# --- field paths -----------------------------------------------------------------------------


class PathProblem(ValueError):
    """A path that does not name a numeric leaf; the message says which segment and why."""


def parse_path(path: str) -> list[tuple[str, str | None]]:
    """``controllers[im].gains.k_f`` -> [("controllers", "im"), ("gains", None), ("k_f", None)]."""
    parts = []
    for segment in path.split("."):
        match = _SEGMENT.match(segment)
        if not match:
            raise PathProblem(f"{segment!r} is not a name or name[key]")
        parts.append((match.group(1), match.group(2)))
    return parts


def _step(node: Any, name: str, key: str | None, data: dict, where: str) -> tuple[Any, Any, Any]:
    """Go down one segment; returns (container, key, value) of the segment's last step."""
    if not isinstance(node, dict) or name not in node:
        known = sorted(k for k in node if k != "sources") if isinstance(node, dict) else []
        if isinstance(node, dict) and where.endswith("model_mismatch") and name in data.get("plant", {}):
            return node, name, data["plant"][name]  # not given yet: the controller's model uses the plant's value
        raise PathProblem(
            f"{where + '.' if where else ''}{name} is not a field of the study"
            + (f" (known here: {', '.join(known)})" if known else "")
        )
    container, index, value = node, name, node[name]
    if key is None:
        return container, index, value
    if not isinstance(value, list):
        raise PathProblem(f"{where + '.' if where else ''}{name} is not a list, so [{key}] does not apply")
    if key.lstrip("-").isdigit():
        i = int(key)
        if not 0 <= i < len(value):
            raise PathProblem(f"{name}[{i}] is out of range (it has {len(value)} entries, from 0)")
        return value, i, value[i]
    names = [item.get("name") for item in value if isinstance(item, dict)]
    if key not in names:
        raise PathProblem(f"{name}[{key}]: no entry named {key!r} (known: {', '.join(map(str, names))})")
    i = names.index(key)
    return value, i, value[i]


def resolve(data: dict, path: str) -> tuple[Any, Any, float]:
    """Where ``path`` points in ``data``: (container, key, current value); the leaf must be a number."""
    node: Any = data
    container, index, where = None, None, ""
    for name, key in parse_path(path):
        container, index, node = _step(node, name, key, data, where)
        where = f"{where}.{name}" if where else name
        if key is not None:
            where += f"[{key}]"
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        raise PathProblem(f"{path} is {type(node).__name__}, not a number")
    return container, index, float(node)


def nominal_value(data: dict, path: str) -> float:
    """The value ``path`` has in the study (a model_mismatch not given: the plant's value)."""
    return resolve(data, path)[2]


def set_value(data: dict, path: str, value: float) -> None:
    """Set the numeric leaf ``path`` of ``data`` (in place); a whole-number field stays an int."""
    container, index, _ = resolve(data, path)
    leaf = container[index] if isinstance(container, list) or index in container else 0.0
    whole = isinstance(leaf, int) and not isinstance(leaf, bool) and float(value).is_integer()
    container[index] = int(value) if whole else float(value)  # the study's validation judges a fraction


def controller_names(data: dict) -> list[str]:
    return [c["name"] for c in data.get("controllers", []) if isinstance(c, dict) and isinstance(c.get("name"), str)]


def check_sweep(sweep: SweepSpec, data: dict) -> tuple[str, str, str] | None:
    """The first problem of ``sweep`` against the study ``data`` (model_dump, mode json) as
    (field, problem, fix), or None: every path names a numeric leaf, the variants exist, the
    run count is within the limit.  Each point's own study is validated when the sweep expands."""
    paths = sweep.field_paths()
    for path in paths:
        try:
            resolve(data, path)
        except PathProblem as exc:
            return (sweep.section(path), str(exc), f"give the path of a number in the study, e.g. {PATH_EXAMPLES}")
    if sweep.controller_model == "nominal" and not any(p.startswith("plant.") for p in paths):
        return (
            "sweep.controller_model",
            "nominal keeps the controllers' model at the study's plant, but no plant field is swept",
            "sweep a plant.<name> field, or remove controller_model",
        )
    if sweep.random is not None:
        for path, dist in sweep.random.fields.items():
            problem = lognormal_problem(dist, nominal_value(data, path))
            if problem:
                return sweep.section(path), problem[0], problem[1]
    if sweep.margin is not None and sweep.margin.criterion.window_s is not None:
        window = sweep.margin.criterion.window_s
        after = data["simulation"]["t_stop_s"] - data["trajectory"]["duration_s"]
        if after < MIN_WINDOWS * window:
            return (
                "sweep.margin.criterion.window_s",
                f"{MIN_WINDOWS} windows of {window:g} s do not fit in the {after:g} s after the move "
                "(simulation.t_stop_s - trajectory.duration_s)",
                f"raise simulation.t_stop_s to at least trajectory.duration_s + {MIN_WINDOWS} x window_s, or "
                "use a shorter window (not shorter than the slowest elastic mode's period)",
            )
    known = controller_names(data)
    for name in sweep.variants or []:
        if name not in known:
            return "sweep.variants", f"{name!r} is not a controller of the study", f"use some of {known}"
    runs = sweep_point_count(sweep) * len(sweep.variants or known)
    if runs > sweep.max_runs:
        return (
            "sweep",
            f"{runs} runs (points x variants) exceed sweep.max_runs = {sweep.max_runs}",
            "use fewer values or samples, fewer variants, or raise sweep.max_runs",
        )
    return None


def lognormal_problem(dist: Distribution, nominal: float) -> tuple[str, str] | None:
    """(problem, fix) when a lognormal draws values that span absurd factors, else None."""
    if dist.distribution != "lognormal":
        return None
    center = nominal if dist.center is None else dist.center
    if center == 0:
        return "a lognormal needs a center other than 0 (it scales the center)", "give a center, or use normal"
    sigma = dist.spread if dist.relative else dist.spread / abs(center)
    if sigma > MAX_LOG_SIGMA:
        low, high = center * math.exp(-4 * min(sigma, 170.0)), center * math.exp(4 * min(sigma, 170.0))
        return (
            f"a lognormal spread of {dist.spread:g} is a sigma of ln(value) of {sigma:g}, so draws span a factor "
            f"of e^{4 * sigma:.3g} either way at four sigma ({low:.3g} to {high:.3g})",
            f"use a spread of at most {MAX_LOG_SIGMA:g} (a factor of {math.exp(MAX_LOG_SIGMA):.3g} per sigma)"
            + ("" if dist.relative else f", i.e. {MAX_LOG_SIGMA * abs(center):.6g} in the field's unit"),
        )
    return None


def sweep_point_count(sweep: SweepSpec) -> int:
    """Points of a grid or random sweep; for a margin, the most probes per variant."""
    if sweep.grid is not None:
        return math.prod(len(axis_values(a)) for a in sweep.grid.values())
    if sweep.random is not None:
        return sweep.random.samples
    assert sweep.margin is not None, "a sweep is a grid, a random sample or a margin"
    return sweep.margin.max_probes
