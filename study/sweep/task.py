"""One run of a sweep, as a dask task: run a variant of a point's study, return its row.

:func:`run_task` runs in a worker process.  The row holds the run's status, the reason of a
failure, the solver statistics and every metric of :mod:`.metrics` (one column per metric,
named ``<signal>_<metric>_<direction>_<unit>``, e.g. ``elastic_max_abs_x_m``); the time series
comes back only when asked for, and ``evaluation`` (the engine's string, e.g. ``radau5/compiled``)
and ``compiled`` say how the run was evaluated.  The worker keeps the closed loop's functions it
loaded, so the many points of one variant pay the build once per process; with ``compile_missing``
a loop its cache lacks is compiled there first (:mod:`.compiled`).
"""

from __future__ import annotations

import os
import time
from functools import lru_cache

import numpy as np
import pandas as pd

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.output.metrics import BOARD_SIGNALS, board_metrics, run_metrics, torque_limit_of, variant_metrics
from pm3rrr.study.run import columns as C
from pm3rrr.study.systems.units import unit_suffix

STATUSES = ("ok", "failed", "error")  # error: the task itself raised (a bug, or a worker lost)
SOLVER_COLUMNS = [
    "solver_steps",
    "solver_nfev",
    "solver_njev",
    "solver_nlu",
    "solve_time_s",
    "build_time_s",
    "run_time_s",
    "run_cpu_s",  # CPU time of the task's process during the run [s] (the tuner's cost)
]
RUN_COLUMNS = [
    "run_key",
    "point",
    "variant",
    "kind",
    "status",
    "reason",
    "failed_at_s",
    *SOLVER_COLUMNS,
    "worker",
    "evaluation",  # how the run was integrated and evaluated: engine.evaluation(), e.g. radau5/compiled
    "compiled",  # its closed loop ran compiled C (False: CasADi's virtual machine)
]
#: solver counts, stored as integers (nullable: a crashed task has none)
COUNT_COLUMNS = ("solver_steps", "solver_nfev", "solver_njev", "solver_nlu")
#: the peak torque of each motor over the whole run [N m] (without them, peak torques needed --timeseries)
TORQUE_COLUMNS = [f"torque_max_abs_run_motor{i}_nm" for i in C.LEGS]
#: what a margin probe adds for its criterion (:func:`stability_columns`): the largest real part of the
#: poles of the loop linearized at rest at the final pose [1/s]; the envelopes of the elastic
#: translation in the first and the last window after the move [m] and the number of windows
LINEAR_COLUMN = "linear_max_real_pole_final_1_s"
WINDOW_COLUMNS = ("elastic_window_first_m", "elastic_window_last_m", "elastic_windows")
#: on a board: the spectral radius of the sampled-data loop linearized at rest at the final pose
#: (:mod:`~pm3rrr.study.run.sampled`; >= 1: unstable)
SAMPLED_COLUMN = "sampled_spectral_radius_final"
STABILITY_COLUMNS = [LINEAR_COLUMN, *WINDOW_COLUMNS, SAMPLED_COLUMN]


def metric_column(signal: str, metric: str, direction: str, unit: str) -> str:
    """e.g. ``tracking_max_abs_x_m``, ``torque_hf_rms_motors_nm``; no suffix for a unit no name
    suffix spells (``observer_estimation_rms_xf2``: X_f2's unit is in the metrics table)."""
    suffix = unit_suffix(unit)
    return f"{signal}_{metric}_{direction}" + (f"_{suffix}" if suffix else "")


@lru_cache(maxsize=1)
def metric_columns() -> tuple[tuple[str, tuple[str, str, str, str]], ...]:
    """(column, (signal, metric, direction, unit)) of every metric :func:`variant_metrics` and
    :func:`board_metrics` compute, in their order (read off a two-sample series, so the list is the
    metrics module's, not a copy); a run without a board has NaN for the board's."""
    t = np.array([0.0, 1.0])
    frame = pd.DataFrame({"variant": "v", "t_s": t, **{c: np.zeros(2) for c in C.timeseries_columns(board=True)[4:]}})
    rows = variant_metrics(frame, 1.0, 1.0) + board_metrics(frame, 1.0, None)
    return tuple(
        (
            metric_column(r["signal"], r["metric"], r["direction"], r["unit"]),
            (r["signal"], r["metric"], r["direction"], r["unit"]),
        )
        for r in rows
    )


def metric_names(board: bool = True) -> list[str]:
    """The runs.parquet metric columns; ``board`` False: without a board's (those of a continuous run)."""
    return [name for name, (signal, *_) in metric_columns() if board or signal not in BOARD_SIGNALS]


def _single_threaded_sampling() -> None:
    """One sampling thread per run: a cluster runs one worker process (one thread each) per core."""
    from pm3rrr.study.run import engine

    engine.SAMPLING_THREADS = 1


#: loops whose Jacobians this process has built, by structure (a linearization per probe reuses them)
_LINEARIZED: dict = {}


def stability_columns(study: Study, variant: str, frame: pd.DataFrame, probe: dict) -> dict:
    """The columns a margin probe's criterion reads (``probe``: ``linear`` and/or ``window_s`` [s])."""
    from pm3rrr.study.output.metrics import window_envelopes
    from pm3rrr.study.run import linear as L

    out: dict = {}
    if probe.get("linear"):
        spec = study.controller(variant)
        bound = L.loop_at_rest(study, spec, L.final_pose(study))
        built = _LINEARIZED.setdefault(bound.system.digest(), bound)
        out[LINEAR_COLUMN] = L.max_real_pole(L.linearize_at_rest(study, spec, "final", built))
    if probe.get("sampled") and study.implementation is not None:
        from pm3rrr.study.run import sampled as S

        spec = study.controller(variant)
        loop = S.SampledLoop.at_rest(study, spec, "final")
        built = _LINEARIZED.setdefault(f"sampled-{loop.system.digest()}", loop)
        out[SAMPLED_COLUMN] = built.like(study, spec).discretized(study.implementation.sample_rate_hz).spectral_radius
    if probe.get("window_s"):
        env = window_envelopes(frame, study.trajectory.duration_s, probe["window_s"])
        out.update(zip(WINDOW_COLUMNS, (float(env[0]), float(env[-1]), int(env.size))))
    return out


def run_task(
    study: Study,
    variant: str,
    key: str,
    timeseries: bool = False,
    compile_missing: bool = False,
    probe: dict | None = None,
) -> dict:
    """Run ``variant`` of ``study``; returns the row (and ``"timeseries"``: the frame, if asked and ok).

    ``compile_missing``: compile the closed loop into this machine's cache first if it is not there
    (:func:`~.compiled.ensure_compiled`; without gcc the run is interpreted, as its row says);
    ``probe``: a margin probe's criterion needs more columns (:func:`stability_columns`)."""
    from pm3rrr.study.run.engine import run_variant

    from .compiled import ensure_compiled

    _single_threaded_sampling()
    start, start_cpu = time.perf_counter(), time.process_time()
    spec = study.controller(variant)
    if compile_missing:
        ensure_compiled(study, spec)
    run = run_variant(study, spec)
    row = {
        "run_key": key,
        "variant": variant,
        "kind": spec.kind,
        "status": run.status,
        "reason": run.error,
        "failed_at_s": run.failed_at_s,
        "build_time_s": run.build_time_s,
        "worker": f"{os.uname().nodename}:{os.getpid()}",
        "evaluation": run.evaluation,
        "compiled": run.compiled,
    }
    if run.stats is not None:
        s = run.stats
        row.update(
            solver_steps=s.steps, solver_nfev=s.nfev, solver_njev=s.njev, solver_nlu=s.nlu, solve_time_s=s.wall_time_s
        )
    if run.status == "ok":
        t_d, t_stop = study.trajectory.duration_s, study.simulation.t_stop_s
        for r in run_metrics(run.timeseries, t_d, t_stop, torque_limit_of(study)):
            row[metric_column(r["signal"], r["metric"], r["direction"], r["unit"])] = r["value"]
        for column, tau in zip(TORQUE_COLUMNS, C.leg_columns("tau", "nm")):
            row[column] = float(np.abs(run.timeseries[tau].to_numpy()).max())
        if probe:
            row.update(stability_columns(study, variant, run.timeseries, probe))
        if timeseries:
            row["timeseries"] = run.timeseries
    row["run_time_s"] = time.perf_counter() - start
    row["run_cpu_s"] = time.process_time() - start_cpu
    return row


def error_row(key: str, variant: str, kind: str, exc: BaseException) -> dict:
    """The row of a task that raised instead of returning (recorded, the sweep goes on)."""
    return {
        "run_key": key,
        "variant": variant,
        "kind": kind,
        "status": "error",
        "reason": f"{type(exc).__name__}: {exc}",
    }


def run_tasks(runs: list[tuple[Study, str, str]], timeseries: bool = False, compile_missing: bool = False) -> list:
    """:func:`run_task` for each (study, variant, key) of ``runs``, in one dask task: a sweep of many
    short runs pays dask's per-task cost (scheduling, messages: a few milliseconds) once per chunk.
    A run that raises is its error row; the others still run."""
    rows = []
    for study, variant, key in runs:
        try:
            rows.append(run_task(study, variant, key, timeseries, compile_missing))
        except Exception as exc:  # recorded, the chunk goes on
            rows.append(error_row(key, variant, study.controller(variant).kind, exc))
    return rows
