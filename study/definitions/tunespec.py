"""The ``tune:`` section of a study file: which gains to tune, for what, under which constraints
(`pm3rrr tune`, docs/tuning.md).

* ``gains``: per variant, the gains to tune (names of ``Gains``: c1, c2, k_f, h_p, h_v, eps1,
  delta1, delta2), each with its bounds and a linear or log scale;
* ``objectives``: one or two weighted sums of metrics named as in runs.parquet
  (``tracking_mean_translation_m``, ``elastic_mean_translation_m``, ...; SI, so a weight carries the
  inverse unit); with two, the trials trace a Pareto front;
* ``constraints``: the peak torque of every joint over the whole run at most ``peak_torque_nm``
  [N m], and optionally metrics at most given bounds;
* ``robust``: the objective over ``samples`` plants drawn like a ``random`` sweep (``fields``,
  ``seed``), as their mean or a percentile, the constraints on the worst plant;
* ``sampler``: optuna's TPE or CMA-ES, ``trials`` per variant, ``seed``.

This module checks what it can alone (bounds, scales, sizes, the sampler against two
objectives); that the variants and gains exist is checked against the study
(:func:`check_tune`), that the metrics exist by the tuner (the metric names live above this layer).
It imports nothing of :mod:`.study` (which imports it).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator
from pydantic_core import PydanticCustomError

from pm3rrr.study.model.record import StudyRecord

from .sweepspec import Distribution

MAX_TRIALS = 2_000  # trials per variant
MAX_ROBUST_SAMPLES = 200  # plants per trial
MAX_TUNED_GAINS = 8  # the Gains model has eight
MAX_SEED = 2**63 - 1  # a seed is stored in tune.db and JSON as a signed 64-bit integer
DEFAULT_MAX_FAILED_TRIALS = 10
#: the gains a variant of each kind reads (bs has no fast control: spec.study.FAST_ONLY_GAINS)
BS_GAINS = ("c1", "c2")
GAIN_NAMES = ("c1", "c2", "k_f", "h_p", "h_v", "eps1", "delta1", "delta2")
#: the settings of a controller tuned like gains (outside ``gains``): the Kalman observer's process noise
TUNED_SETTINGS = ("kalman_process_noise",)
TUNABLE_NAMES = GAIN_NAMES + TUNED_SETTINGS
MAX_NOISE_SEEDS = 20  # gauge-noise realizations per plant
MAX_VALIDATION_SAMPLES = 20_000  # held-out plants


def _error(field: str, problem: str, fix: str) -> PydanticCustomError:
    return PydanticCustomError(
        "study_rule", "{field}: {problem}. Fix: {fix}", {"field": field, "problem": problem, "fix": fix}
    )


class TunedGain(StudyRecord):
    """The range searched for one gain: [low, high] in the gain's unit, on a linear or log scale."""

    low: float = Field(description="smallest value tried")
    high: float = Field(description="largest value tried")
    scale: Literal["linear", "log"] = Field("linear", description="log: sample ln(value) uniformly (both ends > 0)")


class RobustSpec(StudyRecord):
    """The objective over ``samples`` plants drawn as a ``random`` sweep draws them (docs/sweeps.md)."""

    samples: int = Field(gt=0, le=MAX_ROBUST_SAMPLES, description="plants per trial")
    seed: int = Field(
        0, ge=0, le=MAX_SEED, description="draw i depends only on the seed and i (every trial sees the same plants)"
    )
    fields: dict[str, Distribution] = Field(min_length=1, description="field path -> distribution")
    statistic: Literal["mean", "percentile"] = Field("mean", description="of the objective over the plants")
    percentile: float = Field(90.0, gt=0, lt=100, description="statistic percentile: which one [%]")
    noise_seeds: int = Field(
        1,
        ge=1,
        le=MAX_NOISE_SEEDS,
        description="on a board: gauge-noise realizations per plant (realization j runs with "
        "implementation.noise_seed + j), so a trial is not tuned to one noise sequence; runs per trial = "
        "samples x noise_seeds",
    )
    controller_model: Literal["follows_plant", "nominal"] = Field(
        "nominal", description="nominal: the controllers keep the study's plant as their model (as a sweep's)"
    )


class ValidationSpec(StudyRecord):
    """The best gains run on held-out plants after the tuning (drawn from ``robust.fields`` with
    another seed; on a board, plant i with the gauge-noise seed ``seed`` + i)."""

    samples: int = Field(gt=0, le=MAX_VALIDATION_SAMPLES, description="held-out plants per variant")
    seed: int = Field(
        ge=0,
        le=MAX_SEED - MAX_VALIDATION_SAMPLES,
        description="the draws' seed (not robust.seed), and the first noise seed",
    )
    percentile: float = Field(95.0, gt=0, lt=100, description="the percentile reported beside the mean [%]")


class TuneConstraints(StudyRecord):
    """What a trial must meet to count (on the worst plant when robust)."""

    peak_torque_nm: float | None = Field(None, gt=0, description="each joint's peak |torque| over the run [N m]")
    metrics: dict[str, float] = Field(
        default_factory=dict, description="metric name (runs.parquet) -> upper bound (SI)"
    )


class TuneSpec(StudyRecord):
    """Gains tuned per variant by optuna (see the module docstring)."""

    # ``validate`` is read into ``validate_on`` (pydantic's BaseModel has a ``validate``); a dump
    # names it validate_on and loads back
    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    gains: dict[str, dict[str, TunedGain]] = Field(
        min_length=1, description="variant -> gain name -> range, e.g. {im: {k_f: {low: 20, high: 200, scale: log}}}"
    )
    objectives: list[dict[str, float]] = Field(
        min_length=1, max_length=2, description="one or two weighted sums: metric name (runs.parquet) -> weight"
    )
    constraints: TuneConstraints = Field(default_factory=TuneConstraints)
    robust: RobustSpec | None = Field(None, description="the objective over Monte Carlo plants (default: the study's)")
    validate_on: ValidationSpec | None = Field(
        None,
        alias="validate",
        description="after tuning, the best gains on held-out plants: per variant the mean and a percentile of "
        "each metric and the fraction of unstable plants (needs robust)",
    )
    sampler: Literal["tpe", "cmaes"] = Field("tpe", description="optuna's TPE or CMA-ES (one objective only)")
    trials: int = Field(40, gt=0, le=MAX_TRIALS, description="trials per variant")
    seed: int = Field(
        0,
        ge=0,
        le=MAX_SEED,
        description="the samplers' seed: trial k of a variant is sampled with a seed made of it and k, so a "
        "resumed tuning asks what an uninterrupted one asks",
    )
    max_failed_trials: int = Field(
        DEFAULT_MAX_FAILED_TRIALS,
        ge=1,
        le=MAX_TRIALS,
        description="stop (exit 1, with the reason) after this many trials of one variant in a row could not be "
        "evaluated (every run failed, or the objective is not a number)",
    )
    penalty: float = Field(
        10.0, ge=0, description="an infeasible trial's value: objective + penalty x paper-gains objective x violation"
    )

    @model_validator(mode="after")
    def _ranges(self) -> TuneSpec:
        for variant, gains in self.gains.items():
            if not gains:
                raise _error(f"tune.gains.{variant}", "names no gain", "give at least one gain with low and high")
            for name, g in gains.items():
                where = f"tune.gains.{variant}.{name}"
                if name not in TUNABLE_NAMES:
                    raise _error(where, f"{name!r} is not a gain", f"use one of {list(TUNABLE_NAMES)}")
                if not g.low < g.high:
                    raise _error(where, f"low = {g.low:g} is not below high = {g.high:g}", "give low < high")
                if g.scale == "log" and g.low <= 0:
                    raise _error(where, f"a log scale needs low > 0 (got {g.low:g})", "use low > 0 or scale: linear")
        for k, objective in enumerate(self.objectives):
            if not objective:
                raise _error(f"tune.objectives.{k}", "is empty", "give metric: weight pairs")
        if self.validate_on is not None:
            if self.robust is None:
                raise _error(
                    "tune.validate",
                    "draws its plants from tune.robust.fields, and there is no robust section",
                    "add tune.robust (the fields and their spreads) or remove validate",
                )
            if self.validate_on.seed == self.robust.seed:
                raise _error(
                    "tune.validate.seed",
                    f"is robust.seed ({self.robust.seed}): the held-out plants would be the tuning's",
                    "choose another seed",
                )
        if self.sampler == "cmaes" and len(self.objectives) > 1:
            raise _error(
                "tune.sampler", "CMA-ES optimizes one objective", "use sampler: tpe for two objectives (a Pareto front)"
            )
        return self

    def metric_names(self) -> list[tuple[str, str]]:
        """(field, metric) of every metric the section names, in order."""
        out = [(f"tune.objectives.{k}.{m}", m) for k, o in enumerate(self.objectives) for m in o]
        return out + [(f"tune.constraints.metrics.{m}", m) for m in self.constraints.metrics]


def check_tune(tune: TuneSpec, data: dict, gains_model: type[BaseModel]) -> tuple[str, str, str] | None:
    """The first problem of ``tune`` against the study ``data`` (model_dump, mode json) as (field,
    problem, fix), or None: the variants exist, each tuned gain is one its kind reads and both ends
    of its range are values ``gains_model`` (the study's ``Gains``) accepts."""
    from pydantic import ValidationError

    kinds = {c["name"]: c["kind"] for c in data.get("controllers", []) if isinstance(c, dict)}
    for variant, gains in tune.gains.items():
        if variant not in kinds:
            return (
                f"tune.gains.{variant}",
                f"{variant!r} is not a controller of the study",
                f"use some of {list(kinds)}",
            )
        if kinds[variant] == "bs":
            for name in gains:
                if name not in BS_GAINS:
                    return (
                        f"tune.gains.{variant}.{name}",
                        f"kind bs does not have {name} (rigid backstepping reads c1 and c2 only)",
                        "tune c1 and c2 of a bs variant",
                    )
        for name, g in gains.items():
            if name in TUNED_SETTINGS:
                if _discretization(data, variant) != "kalman":
                    return (
                        f"tune.gains.{variant}.{name}",
                        f"{variant} has no Kalman observer ({name} is read by observer_discretization: kalman only)",
                        f"tune {name} of a variant with observer_discretization: kalman, on a board",
                    )
                if g.low <= 0:
                    return (f"tune.gains.{variant}.{name}.low", f"{g.low:g} is not > 0", "give a positive range")
                continue
            for end in ("low", "high"):
                try:
                    gains_model.model_validate({name: getattr(g, end)})
                except ValidationError as exc:
                    return (
                        f"tune.gains.{variant}.{name}.{end}",
                        f"{getattr(g, end):g} is not a valid {name}: {exc.errors()[0]['msg']}",
                        "keep the range within the gain's bounds (`pm3rrr schema`)",
                    )
    return None


def _discretization(data: dict, variant: str) -> str | None:
    """The observer discretization of ``variant`` in the study ``data`` (None without a board)."""
    board = data.get("implementation")
    if not isinstance(board, dict):
        return None
    for c in data.get("controllers", []):
        if isinstance(c, dict) and c.get("name") == variant:
            return c.get("observer_discretization") or board.get("observer_discretization", "zoh")
    return None
