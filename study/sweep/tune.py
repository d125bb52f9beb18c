"""Gain tuning on the sweep cluster: optuna asks, the runs go to dask, the rows to runs.parquet
(`pm3rrr tune`, docs/tuning.md).

A *trial* of a variant is one set of its tuned gains; it is evaluated by running the variant on the
study's plant, or on ``tune.robust.samples`` plants drawn as a ``random`` sweep draws them (the same
plants for every trial), each run an ordinary sweep run (:func:`~.task.run_task`: a row in
runs.parquet, keyed by its study, reused when the folder already holds it).  The objective of a
run is the weighted sum of its metrics (runs.parquet's names, SI); over the plants, their mean or a
percentile.  The constraints (each joint's peak torque, metric bounds) are checked on every plant;
a trial that breaks one by the relative amount v (the largest over plants and constraints) is
told optuna ``objective + penalty x reference x v``, where the reference is the objective at the
study's own gains (the paper's), so that the samplers see how far off it is; a run that fails
counts as v = 1 with the reference as its objective.  The best trial is the best *feasible* one.

The optuna studies (one per variant) live in ``<out>/tune.db`` (SQLite): the same command again
resumes them; trials in flight at an interruption (Ctrl-C, a kill) are marked failed.  Trial k of a
variant is sampled with a seed made of ``tune.seed`` and k, from its complete trials alone, so the
resumed tuning asks what the uninterrupted one asks.  ``tune.max_failed_trials`` trials of a
variant in a row that cannot be evaluated stop the tuning, with the reason.  ``<out>/trials.parquet``
holds one row per trial; ``<out>/tune.json`` the best gains and the comparison at paper and tuned
gains (read by :mod:`~pm3rrr.study.report.tunereport`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pm3rrr.study.definitions.study import Study, StudyError, load_yaml, parse_study
from pm3rrr.study.definitions.sweepspec import RandomSpec, SweepSpec, check_sweep
from pm3rrr.study.definitions.tunespec import TUNED_SETTINGS, TuneSpec
from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.outdir import OutputError

from .plan import PlannedRun, SweepPlan, SweepPoint, point_study, point_values, run_key
from .runner import RunQueue, SweepOutcome, dask_client, planned_entry, prepare_workers, sweep_manifest
from .store import SweepStore, check_sweep_dir, finished_runs
from .task import TORQUE_COLUMNS, metric_names
from .trials import (
    ask_trial,
    best_trial,
    completed,
    failure_streak,
    interrupts_deferred,
    mark_interrupted,
    trials_table,
)
from .validation import (
    NOISE_SEED_FIELD,
    VALIDATION_PROBE,
    has_sampled_column,
    summarize,
    validation_plants,
    with_noise_seeds,
)

TUNE_DB = "tune.db"
TRIALS_FILE = "trials.parquet"
TUNE_JSON = "tune.json"
TUNE_KIND = "tune"  # the manifest's sweep_kind
#: trial columns besides the gains (``gain_<name>``) and objectives (``objective_<k>``, ``raw_objective_<k>``)
TRIAL_COLUMNS = ["variant", "trial", "state", "feasible", "violation", "failed_runs", "runs", "run_cpu_s"]


def is_tune_folder(directory: Path | str) -> bool:
    """Whether ``directory`` is a tuning's folder (a sweep's manifest of kind tune)."""
    import json

    try:
        manifest = json.loads((Path(directory) / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("sweep_kind") == TUNE_KIND


def gain_path(variant: str, gain: str) -> str:
    """The study path of a tuned name: a gain, or a setting of the controller (the Kalman observer's
    process noise)."""
    if gain in TUNED_SETTINGS:
        return f"controllers[{variant}].{gain}"
    return f"controllers[{variant}].gains.{gain}"


def tuned_value(spec, name: str) -> float:
    """The study's own value of a tuned name for controller ``spec``."""
    return float(spec.process_noise if name == "kalman_process_noise" else getattr(spec.gains, name))


@dataclass
class TunePlan:
    """What a tuning runs: the base study, its tune section, the plants (field values per draw)."""

    base: Study
    spec: TuneSpec
    study_file: str
    plants: list[dict[str, float]]
    robust_spec: SweepSpec | None = None
    validation: list[dict[str, float]] = field(default_factory=list)

    @property
    def variants(self) -> list[str]:
        return list(self.spec.gains)

    @property
    def fields(self) -> list[str]:
        gains = [gain_path(v, g) for v, gs in self.spec.gains.items() for g in gs]
        seeds = [NOISE_SEED_FIELD] if any(NOISE_SEED_FIELD in p for p in self.plants + self.validation) else []
        return gains + (list(self.spec.robust.fields) if self.spec.robust else []) + seeds

    def sweep_plan(self) -> SweepPlan:
        """The sweep this tuning is, for the manifest, the workers' compiled loops and the store."""
        spec = self.robust_spec or SweepSpec(grid={f: [0.0] for f in self.fields})
        return SweepPlan(self.base, spec, self.study_file, variants=self.variants)


def _tune_error(path, field: str, problem: str, fix: str) -> StudyError:
    return StudyError(f"{path}: {field}: {problem}. Fix: {fix}")


def plan_tune(base: Study, path: Path | str = "<study>") -> TunePlan:
    """Check the tune section against the metrics and expand the robust plants; raises StudyError."""
    spec = base.tune
    if spec is None:
        raise StudyError(
            f"{path}: has no tune section. Fix: add `tune:` with gains and objectives (see docs/tuning.md, "
            "configs/tuned.yaml)"
        )
    known = set(metric_names()) | set(TORQUE_COLUMNS)
    for where, name in spec.metric_names():
        if name not in known:
            raise _tune_error(
                path, where, f"{name!r} is not a metric of runs.parquet", f"use one of {sorted(metric_names())}"
            )
    plants: list[dict[str, float]] = [{}]
    robust_spec = None
    if spec.robust is not None:
        r = spec.robust
        robust_spec = SweepSpec(
            random=RandomSpec(samples=r.samples, seed=r.seed, fields=r.fields), controller_model=r.controller_model
        )
        problem = check_sweep(robust_spec, base.model_dump(mode="json"))
        if problem:  # the sweep section's words for the robust section's fields
            where, what, fix = (_robust_words(text) for text in problem)
            raise _tune_error(path, where, what, fix)
        plants = with_noise_seeds(base, spec, point_values(robust_spec, base.model_dump(mode="json")))
    validation = validation_plants(base, spec, path) if spec.validate_on is not None else []
    return TunePlan(base, spec, str(path), plants, robust_spec, validation)


def _robust_words(text: str) -> str:
    """A sweep check's message about ``sweep.random.*`` and ``sweep.*`` for ``tune.robust``."""
    return text.replace("sweep.random", "tune.robust").replace("sweep.controller_model", "tune.robust.controller_model")


def load_tune(path: Path | str) -> TunePlan:
    return plan_tune(parse_study(load_yaml(path), path), path)


def trial_study(plan: TunePlan, values: dict[str, float], index: int) -> Study:
    """The base study with ``values`` (gains and plant fields by path) set, validated."""
    spec = plan.robust_spec or SweepSpec(grid={p: [0.0] for p in values} or {"plant.platform_mass_kg": [0.0]})
    return point_study(plan.base, spec, values, plan.study_file, index)


# --- the objective -------------------------------------------------------------------------------


@dataclass
class TrialResult:
    """A trial's objectives (told optuna, with the penalty), raw objectives, violation and costs."""

    values: list[float]
    raw: list[float]
    violation: float
    failed_runs: int
    runs: int
    cpu_s: float

    @property
    def feasible(self) -> bool:
        return self.violation <= 0.0 and self.failed_runs == 0


def run_objectives(spec: TuneSpec, row: dict) -> list[float]:
    """Each objective of one run's row [SI: the weighted metrics' units]."""
    return [float(sum(w * row[m] for m, w in objective.items())) for objective in spec.objectives]


def run_violation(spec: TuneSpec, row: dict) -> float:
    """The largest relative excess of a constraint in one run's row (0: all met)."""
    worst = 0.0
    c = spec.constraints
    if c.peak_torque_nm is not None:
        worst = max([worst] + [row[col] / c.peak_torque_nm - 1.0 for col in TORQUE_COLUMNS])
    for name, bound in c.metrics.items():
        worst = max(worst, row[name] / bound - 1.0 if bound > 0 else row[name] - bound)
    return max(worst, 0.0)


def statistic(spec: TuneSpec, values: list[float]) -> float:
    """The mean, or the robust section's percentile, of one objective over the plants."""
    if spec.robust is not None and spec.robust.statistic == "percentile":
        return float(np.percentile(values, spec.robust.percentile))
    return float(np.mean(values))


def evaluate_trial(spec: TuneSpec, rows: list[dict], reference: list[float] | None) -> TrialResult:
    """A trial's result from its rows (one per plant); ``reference``: the objectives at the paper's
    gains (None while they are evaluated themselves: no penalty)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    failed = len(rows) - len(ok)
    cpu = float(sum(r.get("run_cpu_s") or 0.0 for r in rows))
    n = len(spec.objectives)
    if not ok:
        ref = reference or [math.nan] * n
        return TrialResult([v * (1 + spec.penalty) for v in ref], [math.nan] * n, 1.0, failed, len(rows), cpu)
    per_run = [run_objectives(spec, r) for r in ok]
    raw = [statistic(spec, [p[k] for p in per_run]) for k in range(n)]
    violation = max([run_violation(spec, r) for r in ok] + ([1.0] if failed else [0.0]))
    values = list(raw)
    if reference is not None and violation > 0:
        values = [v + spec.penalty * ref * violation for v, ref in zip(raw, reference)]
    return TrialResult(values, raw, violation, failed, len(rows), cpu)


# --- the loop ------------------------------------------------------------------------------------


@dataclass
class TuneOutcome(SweepOutcome):
    """A sweep's counts, and the trials told per variant."""

    trials: dict[str, int] = field(default_factory=dict)
    resumed: dict[str, int] = field(default_factory=dict)
    stopped: str = ""  # why the tuning stopped before its trials were complete (tune.max_failed_trials)


def definition_hash(plan: TunePlan) -> str:
    """What the trials of a folder depend on: the base study and the tune section but its trial count."""
    import hashlib
    import json

    text = json.dumps(
        {"study": plan.base.digest(), "tune": plan.spec.model_dump(mode="json", exclude={"trials"})}, sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()


def open_studies(plan: TunePlan, out_dir: Path) -> dict:
    """The optuna study of each variant in ``<out>/tune.db``, created or resumed (refused when the
    folder's trials were made by another study or tune section: their values would mix); trials a
    killed process left running are marked failed."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    definition = definition_hash(plan)
    storage = optuna.storages.RDBStorage(f"sqlite:///{out_dir / TUNE_DB}")
    directions: list = ["minimize"] * len(plan.spec.objectives)
    studies = {}
    for variant in plan.variants:
        name = f"tune-{variant}"
        existing = [s.study_name for s in optuna.get_all_study_summaries(storage)]
        if name in existing:
            old = optuna.load_study(study_name=name, storage=storage)
            if old.user_attrs.get("definition") != definition:
                raise OutputError(
                    f"{out_dir / TUNE_DB}: holds the trials of another study or tune section (only tune.trials "
                    "may change between runs into one folder). Fix: choose another --out"
                )
            mark_interrupted(old)  # the trials a killed process left running
        studies[variant] = optuna.create_study(
            study_name=name,
            storage=storage,
            directions=directions,
            load_if_exists=True,
        )
        studies[variant].set_user_attr("definition", definition)
    return studies


def run_tune(
    plan: TunePlan,
    out_dir: Path | str,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    compile_loops: bool = True,
) -> TuneOutcome:
    """Tune every variant of ``plan`` (``tune.trials`` complete trials each, a trial per variant per
    round), then run the paper's and the best gains on the study's plant; writes runs.parquet,
    trials.parquet, tune.json and the manifest into ``out_dir``.  ``on_progress(done, total)``
    counts complete trials."""
    started = time.perf_counter()
    out_dir = check_sweep_dir(out_dir, plan.base.name)
    outcome = TuneOutcome(out_dir)
    sweep_plan = plan.sweep_plan()
    store = SweepStore(out_dir, plan.fields, flush_every=25)
    done = finished_runs(out_dir)
    planned: list[dict] = []
    spec = plan.spec
    stack = ExitStack()
    queue: list[RunQueue] = []

    def cluster() -> RunQueue:
        if not queue:
            client, info = stack.enter_context(dask_client(workers, scheduler))
            outcome.cluster = info
            prepare_workers(client, info, sweep_plan, compile_loops)
            queue.append(RunQueue(client, store, outcome, False, None, compile_loops))
            # held-out plants: each run also linearizes its sampled loop (its stability)
            queue.append(RunQueue(client, store, outcome, False, None, compile_loops, VALIDATION_PROBE))
        return queue[0]

    if scheduler:  # connect before anything is written: a wrong address leaves the folder as it was
        try:
            cluster()
        except BaseException:
            stack.close()
            raise
    out_dir.mkdir(parents=True, exist_ok=True)
    studies = open_studies(plan, out_dir)
    outcome.resumed = {v: len(completed(s)) for v, s in studies.items()}
    total = spec.trials * len(plan.variants)

    def evaluate(requests: dict[tuple, dict[str, float]], held_out: bool = False) -> dict[tuple, list[dict]]:
        """Run each request (tag -> gain values by path) on every plant (``held_out``: the validation's
        plants, each run probed for its sampled loop's stability); rows per tag, reused where stored."""
        rows: dict[tuple, list[dict]] = {tag: [] for tag in requests}
        waiting: dict[str, list[tuple]] = {}
        plants = plan.validation if held_out else plan.plants
        for tag, gains in requests.items():
            variant = tag[0]
            for i, plant in enumerate(plants):
                values = {**gains, **plant}
                study = trial_study(plan, values, i)
                run = PlannedRun(SweepPoint(i, values, study), variant, run_key(study, variant))
                planned.append(planned_entry(run))
                outcome.planned += 1
                if run.key in done and not (held_out and not has_sampled_column(done[run.key])):
                    outcome.reused += 1
                    rows[tag].append(done[run.key])
                    continue
                if run.key not in waiting:
                    cluster()
                    queue[1 if held_out else 0].submit(run)
                waiting.setdefault(run.key, []).append(tag)
        if waiting:
            for run, row in queue[1 if held_out else 0].rows():
                for tag in waiting.pop(run.key, []):
                    rows[tag].append(row)
                done[run.key] = row
                if not waiting:
                    break
        return rows

    trial_rows: list[dict] = []
    with stack:
        try:
            paper: dict[tuple, dict[str, float]] = {(v, "paper"): {} for v in plan.variants}
            paper_rows = evaluate(paper)
            reference = {v: evaluate_trial(spec, paper_rows[(v, "paper")], None).raw for v in plan.variants}
            if on_progress:
                on_progress(sum(outcome.resumed.values()), total)
            in_flight: dict[tuple, tuple] = {}  # (variant, number) -> (trial, gains by path)
            try:
                while not outcome.stopped:
                    with interrupts_deferred():  # a signal inside a storage write would surface as its error
                        for v, study in studies.items():
                            if len(completed(study)) < spec.trials:
                                trial = ask_trial(study, spec)
                                gains = in_flight.setdefault((v, trial.number), (trial, {}))[1]
                                for g, r in spec.gains[v].items():
                                    gains[gain_path(v, g)] = trial.suggest_float(g, r.low, r.high, log=r.scale == "log")
                    if not in_flight:
                        break
                    results = evaluate({tag: gains for tag, (_, gains) in in_flight.items()})
                    with interrupts_deferred():
                        for tag, (trial, _) in list(in_flight.items()):
                            v = tag[0]
                            result = evaluate_trial(spec, results[tag], reference[v])
                            for key, value in (
                                ("raw", result.raw),
                                ("violation", result.violation),
                                ("failed_runs", result.failed_runs),
                                ("runs", result.runs),
                                ("run_cpu_s", result.cpu_s),
                            ):
                                trial.set_user_attr(key, value)
                            studies[v].tell(trial, result.values if len(result.values) > 1 else result.values[0])
                            del in_flight[tag]
                            outcome.stopped = outcome.stopped or failure_streak(studies[v], spec, v, results[tag])
                    if on_progress:
                        on_progress(sum(len(completed(s)) for s in studies.values()), total)
            except BaseException:  # Ctrl-C or SIGTERM in any phase, a lost cluster: no trial left RUNNING
                with interrupts_deferred():
                    for study in studies.values():
                        mark_interrupted(study)
                raise
            outcome.trials = {v: len(completed(s)) for v, s in studies.items()}
            if outcome.stopped:
                trial_rows = trials_table(studies, spec)
                write_trials(out_dir, trial_rows)
                return outcome
            best = {v: best_trial(studies[v], spec, reference[v]) for v in plan.variants}
            tuned = {(v, "tuned"): {gain_path(v, g): x for g, x in b["gains"].items()} for v, b in best.items() if b}
            nominal = TunePlan(plan.base, spec, plan.study_file, [{}], None)
            final_rows = _evaluate_nominal(nominal, paper, tuned, evaluate, plan)
            validation = {}
            if spec.validate_on is not None and tuned:
                held = evaluate(tuned, held_out=True)
                validation = {v: summarize(rows, spec.validate_on.percentile) for (v, _), rows in held.items()}
            trial_rows = trials_table(studies, spec)
            write_tune_files(out_dir, plan, trial_rows, best, final_rows, reference, validation)
        except KeyboardInterrupt:
            outcome.interrupted = True
            for q in queue:
                q.cancel()
        finally:
            store.flush()
            outcome.wall_time_s = time.perf_counter() - started
            manifest = sweep_manifest(sweep_plan, outcome, planned)
            manifest["tune"] = spec.model_dump(mode="json")
            manifest["sweep_kind"] = TUNE_KIND
            store.write_manifest(manifest)
    return outcome


def _evaluate_nominal(nominal: TunePlan, paper: dict, tuned: dict, evaluate, plan: TunePlan) -> dict:
    """Rows of every variant at the paper's and the tuned gains on the study's own plant."""
    saved = plan.plants
    plan.plants = nominal.plants
    try:
        return evaluate({**paper, **tuned})
    finally:
        plan.plants = saved


def write_trials(out_dir: Path, trial_rows: list[dict]) -> None:
    """trials.parquet, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    sink = pa.BufferOutputStream()
    pq.write_table(pa.Table.from_pandas(pd.DataFrame(trial_rows), preserve_index=False), sink)
    atomic_write_bytes(out_dir / TRIALS_FILE, sink.getvalue().to_pybytes())


def write_tune_files(
    out_dir: Path, plan: TunePlan, trial_rows, best, final_rows, reference, validation: dict | None = None
) -> None:
    """trials.parquet and tune.json (the best gains, the rows at paper and tuned gains, the held-out
    plants' summary), atomically."""
    import orjson

    write_trials(out_dir, trial_rows)
    keep = set(metric_names()) | set(TORQUE_COLUMNS) | {"status", "reason", "variant"}
    data = {
        "study": plan.base.name,
        "study_file": plan.study_file,
        "tune": plan.spec.model_dump(mode="json"),
        "paper_gains": {
            v: {g: tuned_value(plan.base.controller(v), g) for g in plan.spec.gains[v]} for v in plan.variants
        },
        "reference_objectives": reference,
        "best": best,
        "rows": {
            f"{v}:{which}": [{k: r.get(k) for k in keep if k in r} for r in rows]
            for (v, which), rows in final_rows.items()
        },
        "plants": len(plan.plants),
        "validation": validation or {},
        "board": plan.base.implementation.model_dump(mode="json") if plan.base.implementation else None,
    }
    atomic_write_bytes(out_dir / TUNE_JSON, orjson.dumps(data, option=orjson.OPT_INDENT_2 | orjson.OPT_SERIALIZE_NUMPY))
