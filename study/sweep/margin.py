"""Stability margins: per variant, the value of one field at which the closed loop stops meeting a
criterion, found by bisection (a sweep of kind ``margin``, docs/sweeps.md).

For ``plant.stiffness_scale``, epsilon^2 = 1 / k_s and k_s scales with ``stiffness_scale``, so the
softest scale at which a variant still meets the criterion gives its largest epsilon, epsilon_max =
epsilon(1) / sqrt(scale).  With ``linear_poles`` or ``window_growth`` that is a stability margin;
the paper's bound on epsilon (eq. 69) is a sufficient condition of its own, evaluated by `pm3rrr
analyze` (docs/analysis.md).  Probes run without the wall-time limit (:func:`without_wall_limit`):
their work is bounded by ``limits.max_solver_steps``, which does not depend on the machine's load.

:class:`Bisection` is the search alone (values in, pass/fail in): it probes both ends first,
then halves the bracket (geometric mean on a log scale) until it is within the tolerance.  It
assumes one change of verdict between the ends; a criterion that flips back and forth inside the
bracket gives one of its changes.  :func:`run_margin` runs the probes of every variant on the
cluster at once; each probe is an ordinary sweep run (stored in runs.parquet, reused on resume).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pm3rrr.study.definitions.sweepspec import MarginCriterion, MarginSpec

from .plan import PlannedRun, SweepPlan, SweepPoint, point_study, run_key
from .runner import (
    RunQueue,
    SweepError,
    SweepOutcome,
    dask_client,
    planned_entry,
    prepare_workers,
    record_evaluation,
    sweep_manifest,
)
from .store import SweepStore, check_sweep_dir, finished_runs
from .task import LINEAR_COLUMN, WINDOW_COLUMNS, metric_column

MARGIN_COLUMNS = ["variant", "status", "margin", "fails_at", "bracket_rel", "probes", "epsilon_max", "criterion"]
MARGIN_STATUSES = {
    "bracketed": "the criterion holds at margin and fails at fails_at, within the tolerance",
    "holds_throughout": "the criterion holds at both ends: the margin lies beyond fails_at",
    "fails_throughout": "the criterion fails at passes_at already: the margin lies beyond passes_at",
    "not_converged": "max_probes reached before the bracket was within the tolerance",
}


@dataclass
class Bisection:
    """Bisect between ``passes_at`` (criterion expected to hold) and ``fails_at``."""

    passes_at: float
    fails_at: float
    scale: str = "log"
    tolerance: float = 0.02
    max_probes: int = 24
    probes: list[tuple[float, bool]] = field(default_factory=list)
    status: str | None = None  # None while searching, else a key of MARGIN_STATUSES
    good: float | None = None
    bad: float | None = None

    def wanted(self) -> list[float]:
        """The values to probe next (empty when the search is over or waits for a verdict)."""
        if self.status is not None:
            return []
        seen = {v for v, _ in self.probes}
        if self.good is None:
            return [v for v in (self.passes_at, self.fails_at) if v not in seen]
        return [self.midpoint()]

    def ends(self) -> tuple[float, float]:
        """(good, bad): the bracket's ends, once both are known."""
        if self.good is None or self.bad is None:
            raise ValueError("the margin is not bracketed yet")
        return self.good, self.bad

    def midpoint(self) -> float:
        good, bad = self.ends()
        if self.scale == "log":
            return math.sqrt(good * bad)
        return 0.5 * (good + bad)

    def converged(self) -> bool:
        good, bad = self.ends()
        return abs(good - bad) <= self.tolerance * max(abs(good), abs(bad))

    def record(self, value: float, passed: bool) -> None:
        self.probes.append((value, passed))
        verdicts = dict(self.probes)
        if self.good is None:
            if self.passes_at not in verdicts or self.fails_at not in verdicts:
                return
            if not verdicts[self.passes_at]:
                self.status = "fails_throughout"
            elif verdicts[self.fails_at]:
                self.status = "holds_throughout"
            self.good, self.bad = self.passes_at, self.fails_at
        elif passed:
            self.good = value
        else:
            self.bad = value
        if self.status is None and self.converged():
            self.status = "bracketed"
        elif self.status is None and len(self.probes) >= self.max_probes:
            self.status = "not_converged"

    def bracket_rel(self) -> float:
        good, bad = self.ends()
        return abs(good - bad) / max(abs(good), abs(bad))


def criterion_passes(row: dict, criterion: MarginCriterion, reference: dict | None = None) -> bool:
    """Whether a run's row meets the criterion; a run that did not solve never does.  ``reference``:
    the row of the same variant's continuous run (criterion near_continuous)."""
    if row.get("status") != "ok":
        return False
    if criterion.kind == "solver_fails":
        return True
    if criterion.kind == "near_continuous":
        assert reference is not None, "near_continuous compares with the continuous run"
        return all(row[m] <= (1.0 + criterion.tolerance) * reference[m] for m in criterion.metrics)
    if criterion.kind == "tracking_error":
        worst = max(row[metric_column("tracking", "max_abs_run", d, "m")] for d in ("x", "y"))
        return worst <= criterion.threshold_m
    if criterion.kind == "linear_poles":
        return row[LINEAR_COLUMN] < 0.0
    if criterion.kind == "window_growth":
        first, last = row[WINDOW_COLUMNS[0]], row[WINDOW_COLUMNS[1]]
        return last <= max(criterion.ratio() * first, criterion.floor_m)
    for direction, unit in (("x", "m"), ("y", "m"), ("phi", "rad")):
        residual = row[metric_column("elastic", "residual_max", direction, unit)]
        during = row[metric_column("elastic", "max_abs", direction, unit)]
        if residual > criterion.ratio() * during:
            return False
    return True


def continuous_references(plan: SweepPlan) -> dict[str, dict]:
    """Per variant, the row of its continuous run (the base study without ``implementation:``), run
    here once, for the criterion near_continuous; a metric it names that runs.parquet does not have,
    or a continuous run that fails, is an error naming the field."""
    from .task import metric_names, run_task

    criterion = plan.spec.margin.criterion
    unknown = [m for m in criterion.metrics if m not in metric_names()]
    if unknown:
        raise SweepError(
            f"sweep.margin.criterion.metrics: {unknown[0]!r} is not a runs.parquet metric column. "
            f"Fix: use some of {', '.join(metric_names()[:4])}, ... (docs/sweeps.md)"
        )
    study = plan.base.model_copy(update={"implementation": None})
    rows = {}
    for variant in plan.variants:
        row = run_task(study, variant, f"continuous-{variant}", compile_missing=True)
        if row["status"] != "ok":
            raise SweepError(
                f"sweep.margin.criterion: near_continuous needs the continuous run of {variant}, and it failed: "
                f"{row['reason']}. Fix: use another criterion",
                bad_input=False,
            )
        rows[variant] = row
    return rows


def probe_options(criterion: MarginCriterion) -> dict | None:
    """What a probe's task must add to its row for ``criterion`` (:func:`~.task.stability_columns`)."""
    if criterion.kind == "linear_poles":
        return {"linear": True}
    if criterion.kind == "window_growth":
        return {"window_s": criterion.window_s}
    return None


def has_columns(row: dict, criterion: MarginCriterion) -> bool:
    """Whether a stored row holds what ``criterion`` reads (a probe run for another criterion may not)."""
    if row.get("status") != "ok":
        return True
    needed = {"linear_poles": (LINEAR_COLUMN,), "window_growth": WINDOW_COLUMNS[:2]}.get(criterion.kind, ())
    return all(name in row and not pd.isna(row[name]) for name in needed)


def without_wall_limit(study):
    """A probe's study: its runs limited in solver steps only (limits.max_solver_steps), since a limit
    in wall time depends on the machine's load and would make the margin depend on it too."""
    return study.model_copy(update={"limits": study.limits.model_copy(update={"max_wall_time_s": math.inf})})


def epsilon_at(plan: SweepPlan, scale: float) -> float | None:
    """epsilon at a stiffness scale (epsilon^2 = epsilon_sq_scale / k_s; None if the field is another)."""
    if plan.spec.margin.field != "plant.stiffness_scale":
        return None
    return float(plan.base.plant.scaled(stiffness_scale=scale).derived().epsilon)


def margins_table(plan: SweepPlan, searches: dict[str, Bisection]) -> pd.DataFrame:
    spec = plan.spec.margin
    rows = []
    for variant, b in searches.items():
        bracketed = b.status in ("bracketed", "not_converged")
        rows.append(
            {
                "variant": variant,
                "status": b.status or "not_run",
                # holds throughout: the criterion holds at fails_at too, the farthest value known to hold
                "margin": (b.bad if b.status == "holds_throughout" else b.good)
                if b.good is not None and b.status != "fails_throughout"
                else math.nan,
                "fails_at": b.bad if bracketed else math.nan,
                "bracket_rel": b.bracket_rel() if bracketed else math.nan,
                "probes": len(b.probes),
                "epsilon_max": (epsilon_at(plan, b.ends()[0]) or math.nan) if bracketed else math.nan,
                "criterion": spec.criterion.kind,
            }
        )
    return pd.DataFrame(rows, columns=MARGIN_COLUMNS)


def margin_lines(table: pd.DataFrame, spec: MarginSpec) -> list[str]:
    lines = [f"margin of {spec.field} ({spec.criterion.kind}), from {spec.passes_at:g} towards {spec.fails_at:g}:"]
    for r in table.itertuples():
        if r.status in ("bracketed", "not_converged"):
            eps = f", epsilon_max = {r.epsilon_max:.4g}" if not math.isnan(r.epsilon_max) else ""
            lines.append(
                f"  {r.variant}: holds at {r.margin:.5g}, fails at {r.fails_at:.5g}{eps} ({r.probes} probes"
                f"{', not converged' if r.status == 'not_converged' else ''})"
            )
        else:
            lines.append(f"  {r.variant}: {MARGIN_STATUSES.get(r.status, r.status)} ({r.probes} probes)")
    return lines


def run_margin(
    plan: SweepPlan,
    out_dir: Path | str,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    timeseries: bool = False,
    on_start: Callable[[int, int], None] | None = None,
    on_result: Callable[[dict], None] | None = None,
    compile_loops: bool = True,
) -> SweepOutcome:
    """Bisect the margin of every variant; probes run on the cluster (started only if a probe is not
    already in the folder; ``compile_loops`` as in :func:`~.runner.run_sweep`).  The margins go to
    margins.parquet and the manifest."""
    started = time.perf_counter()
    out_dir = check_sweep_dir(out_dir, plan.base.name)
    spec = plan.spec.margin
    outcome = SweepOutcome(out_dir)
    store = SweepStore(out_dir, plan.fields, flush_every=1)  # writes nothing until a probe has finished
    done = finished_runs(out_dir)
    searches = {
        v: Bisection(spec.passes_at, spec.fails_at, spec.scale, spec.tolerance, spec.max_probes) for v in plan.variants
    }
    planned: list[dict] = []
    references = continuous_references(plan) if spec.criterion.kind == "near_continuous" else {}
    outstanding: dict[str, int] = {v: 0 for v in plan.variants}
    stack = ExitStack()
    queue: RunQueue | None = None

    def probe(variant: str, value: float) -> PlannedRun:
        index = len(searches[variant].probes) + outstanding[variant]
        values = {spec.field: value}
        study = without_wall_limit(point_study(plan.base, plan.spec, values, plan.study_file, index))
        point = SweepPoint(index, values, study)
        run = PlannedRun(point, variant, run_key(point.study, variant))
        planned.append(planned_entry(run))
        return run

    def advance(variant: str) -> None:
        """Record reused probes at once; submit the first that is not in the folder."""
        nonlocal queue
        search = searches[variant]
        while outstanding[variant] == 0 and search.wanted():
            for value in search.wanted():
                run = probe(variant, value)
                outcome.planned += 1
                if run.key in done and has_columns(done[run.key], spec.criterion):
                    outcome.reused += 1
                    record_evaluation(outcome, run.key, done[run.key])
                    search.record(value, criterion_passes(done[run.key], spec.criterion, references.get(variant)))
                    continue
                if queue is None:
                    client, info = stack.enter_context(dask_client(workers, scheduler))
                    outcome.cluster = info
                    prepare_workers(client, info, plan, compile_loops)
                    queue = RunQueue(
                        client, store, outcome, timeseries, on_result, compile_loops, probe_options(spec.criterion)
                    )
                    if on_start:
                        on_start(0, outcome.reused)
                queue.submit(run)
                outstanding[variant] += 1

    with stack:
        try:
            for variant in plan.variants:
                advance(variant)
            if queue is not None:
                for run, row in queue.rows():
                    outstanding[run.variant] -= 1
                    passed = criterion_passes(row, spec.criterion, references.get(run.variant))
                    searches[run.variant].record(run.point.values[spec.field], passed)
                    advance(run.variant)
                    if on_start:  # the number of probes grows as the searches go on
                        on_start(outcome.planned - outcome.reused, outcome.reused)
        except KeyboardInterrupt:
            outcome.interrupted = True
            if queue is not None:
                queue.cancel()
        except SweepError:  # no cluster: nothing ran, the folder stays as it was
            raise
        except BaseException:
            _write_margins(plan, store, outcome, searches, planned, started)
            raise
        _write_margins(plan, store, outcome, searches, planned, started)
    return outcome


def _write_margins(
    plan: SweepPlan,
    store: SweepStore,
    outcome: SweepOutcome,
    searches: dict[str, Bisection],
    planned: list[dict],
    started: float,
) -> None:
    """Flush the probes, write margins.parquet and the manifest (also after an interruption)."""
    store.flush()
    outcome.wall_time_s = time.perf_counter() - started
    table = margins_table(plan, searches)
    store.write_margins(table)
    manifest = sweep_manifest(plan, outcome, planned)
    manifest["margins"] = table.to_dict("records")
    store.write_manifest(manifest)
    outcome.margin_lines = margin_lines(table, plan.spec.margin)  # type: ignore[attr-defined]
