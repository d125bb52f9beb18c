"""The tuned gains on held-out plants (`pm3rrr tune`'s ``tune.validate``, docs/tuning.md).

The plants are drawn from ``tune.robust.fields`` as a ``random`` sweep draws them, with the
validation's own seed (not the tuning's); on a board, plant i runs with the gauge-noise seed
``validate.seed + i`` (the tuning's noise seeds are ``implementation.noise_seed + j``, j <
``robust.noise_seeds``; a plan whose ranges overlap is refused).  Each run is an ordinary sweep run
with one more column: the spectral radius of the sampled-data loop linearized at rest at the final
pose (:data:`~.task.SAMPLED_COLUMN`).  A plant counts as *unstable* when its run failed (the solver
or the workspace gave up) or that radius is at least 1.
"""

from __future__ import annotations

import math

import numpy as np

from pm3rrr.study.definitions.study import Study, StudyError
from pm3rrr.study.definitions.sweepspec import RandomSpec, SweepSpec
from pm3rrr.study.definitions.tunespec import TuneSpec

from .plan import point_values
from .task import SAMPLED_COLUMN, TORQUE_COLUMNS, metric_names

NOISE_SEED_FIELD = "implementation.noise_seed"
#: what a validation run's task adds (:func:`~.task.stability_columns`)
VALIDATION_PROBE = {"sampled": True}


def noise_seeds(base: Study, spec: TuneSpec) -> list[int]:
    """The gauge-noise seeds of each plant of the tuning (one, the study's, without a board)."""
    if base.implementation is None or spec.robust is None:
        return []
    return [base.implementation.noise_seed + j for j in range(spec.robust.noise_seeds)]


def with_noise_seeds(base: Study, spec: TuneSpec, plants: list[dict[str, float]]) -> list[dict[str, float]]:
    """Each plant once per noise seed (:func:`noise_seeds`); the plants as they are without a board."""
    seeds = noise_seeds(base, spec)
    if not seeds:
        return plants
    return [{**plant, NOISE_SEED_FIELD: float(seed)} for plant in plants for seed in seeds]


def validation_plants(base: Study, spec: TuneSpec, path) -> list[dict[str, float]]:
    """The held-out plants (field values per draw, with their noise seed on a board)."""
    v, r = spec.validate_on, spec.robust
    assert v is not None and r is not None
    draws = SweepSpec(random=RandomSpec(samples=v.samples, seed=v.seed, fields=r.fields))
    plants = point_values(draws, base.model_dump(mode="json"))
    if base.implementation is None:
        return plants
    tuning = set(noise_seeds(base, spec))
    held_out = range(v.seed, v.seed + v.samples)
    if tuning & set(held_out):
        raise StudyError(
            f"{path}: tune.validate.seed: the held-out plants' noise seeds {v.seed} ... {v.seed + v.samples - 1} "
            f"include a tuning noise seed ({sorted(tuning)[0]} ... {sorted(tuning)[-1]}: implementation.noise_seed "
            "+ j). Fix: choose a validate.seed beyond them"
        )
    return [{**plant, NOISE_SEED_FIELD: float(seed)} for plant, seed in zip(plants, held_out)]


def has_sampled_column(row: dict) -> bool:
    """Whether a stored row can serve a validation: a failed run, or one with its sampled loop's radius."""
    value = row.get(SAMPLED_COLUMN)
    return row.get("status") != "ok" or (value is not None and not (isinstance(value, float) and math.isnan(value)))


def is_unstable(row: dict) -> bool:
    """A failed run, or a sampled loop whose linearization has an eigenvalue on or outside the unit circle."""
    if row.get("status") != "ok":
        return True
    radius = row.get(SAMPLED_COLUMN)
    return radius is not None and not (isinstance(radius, float) and math.isnan(radius)) and radius >= 1.0


def summarize(rows: list[dict], percentile: float) -> dict:
    """Per metric (runs.parquet's names, SI) the mean and the ``percentile`` over the plants whose run
    solved, the unstable fraction and the counts."""
    ok = [r for r in rows if r.get("status") == "ok"]
    metrics = {}
    for name in [*metric_names(), *TORQUE_COLUMNS]:
        values = np.array([r[name] for r in ok if r.get(name) is not None], float)
        values = values[np.isfinite(values)]
        if values.size:
            metrics[name] = {"mean": float(values.mean()), "percentile": float(np.percentile(values, percentile))}
    radii = [r.get(SAMPLED_COLUMN) for r in rows]
    finite = [x for x in radii if x is not None and np.isfinite(x)]
    unstable = sum(is_unstable(r) for r in rows)
    return {
        "plants": len(rows),
        "failed": len(rows) - len(ok),
        "unstable": unstable,
        "unstable_fraction": unstable / len(rows) if rows else math.nan,
        "spectral_radius_max": max(finite) if finite else None,
        "percentile": percentile,
        "metrics": metrics,
    }
