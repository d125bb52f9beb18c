"""Checks with importers the project does not drive itself: ``fmpy.simulate_fmu`` at its default
options, and DNV's libcosim (libcosimpy), against the monolithic engine.

* every FMU: ``fmpy.simulate_fmu(path)`` with no options must start and reach the stop time;
* plant + controller in libcosim at a fixed step (zero-order hold of every signal), and each
  closed-loop FMU in libcosim and in fmpy (CS at the communication step, ME with fmpy's CVode),
  compared with the monolithic run: SPEC 6 metrics on the same sample times (the FMU run's), and on
  the engine's full output grid for reference.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pm3rrr.study.control.closedloop import loop_output_ports
from pm3rrr.study.definitions.study import Study

from . import libcosim
from .comparison import metric_comparison
from .cosim import Fmu, to_timeseries

#: the closed-loop FMUs' outputs the time series reads
LOOP_RECORD = [name for port in loop_output_ports().values() for name in port.signal_names]

CLOSEDLOOP_STEP_S = 1e-3
CLOSEDLOOP_TOLERANCE_PCT = 0.5
LIBCOSIM_STEP_S = 1e-5
#: libcosim's fixed-step master couples plant and controller Jacobi-style with a zero-order hold: each
#: slave sees the other's outputs of the last communication point.  At 1e-5 s that costs a few percent on
#: the small tracking metrics (the project's own `hold` coupling: ~4.5 % for sp); the closed-loop FMU is
#: the accurate way to run the paper's system in such importers
LIBCOSIM_TOLERANCE_PCT = 10.0
#: fmpy's CVode on a sampled loop (a board's): CVode restarts at every instant, at order 1; the
#: study's tolerance (1e-6) leaves 1.2 % on bs's small elastic metrics, 1e-10 leaves 1e-6 relative
SAMPLED_ME_TOLERANCE = 1e-10
#: why libcosim does not co-simulate plant + board FMUs (the closed-loop FMU runs in it)
LIBCOSIM_BOARD_PAIR = (
    "skipped: libcosim's fixed-step master reads each slave's outputs right after its step, before it sets "
    "the inputs at that time (Jacobi), so a board would sample the plant one period late; the closed-loop "
    "FMU runs in libcosim"
)


def default_simulation(path: Path) -> dict:
    """``fmpy.simulate_fmu(path)`` at default options: did it start, did it reach the stop time?"""
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(path))
    stop = float(md.defaultExperiment.stopTime)
    row: dict[str, Any] = {
        "fmu": Path(path).name,
        "importer": "fmpy.simulate_fmu (defaults)",
        "started": False,
        "finished": False,
        "samples": 0,
        "t_end_s": np.nan,
        "error": "",
    }
    wall = time.perf_counter()
    try:
        result = simulate_fmu(str(path))
    except Exception as exc:  # any importer failure is a finding, reported in the table
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    row.update(
        started=len(result) > 0,
        samples=len(result),
        t_end_s=float(result["time"][-1]),
        wall_time_s=time.perf_counter() - wall,
    )
    row["finished"] = bool(abs(row["t_end_s"] - stop) <= 1e-9 * max(1.0, stop))
    return row


def fmpy_closed_loop(path: Path, variant: str, kind: str, step_s: float, t_stop: float) -> pd.DataFrame:
    """A closed-loop FMU in fmpy: Co-Simulation at ``step_s`` or Model Exchange (CVode), sampled every
    step (a sampled loop: CVode at :data:`SAMPLED_ME_TOLERANCE`, no extra rows at its time events)."""
    from fmpy import simulate_fmu

    sampled = kind == "ModelExchange" and Fmu.open(path).sample_period_s is not None
    result = simulate_fmu(
        str(path),
        fmi_type=kind,
        stop_time=t_stop,
        step_size=step_s if kind == "CoSimulation" else None,
        output_interval=step_s,
        output=LOOP_RECORD,
        **({"relative_tolerance": SAMPLED_ME_TOLERANCE, "record_events": False} if sampled else {}),
    )
    raw = pd.DataFrame({k: result[k] for k in LOOP_RECORD})
    return to_timeseries(raw, np.asarray(result["time"]), variant)


def closed_loop_rows(
    study: Study,
    path: Path,
    variant: str,
    mono: pd.DataFrame,
    step_s: float = CLOSEDLOOP_STEP_S,
    importers=("fmpy CS", "fmpy ME", "libcosim"),
) -> list[dict]:
    """One closed-loop FMU in each importer against the monolithic run."""
    t_stop = study.simulation.t_stop_s
    rows = []
    for importer in importers:
        head = {"fmu": Path(path).name, "variant": variant, "importer": importer, "step_s": step_s}
        wall = time.perf_counter()
        try:
            if importer == "libcosim":
                run = libcosim.closed_loop(path, variant, step_s, t_stop)
            else:
                run = fmpy_closed_loop(
                    path, variant, "CoSimulation" if importer == "fmpy CS" else "ModelExchange", step_s, t_stop
                )
        except Exception as exc:  # reported, and the verdict fails
            rows.append({**head, "status": f"failed: {type(exc).__name__}: {exc}", "passed": False})
            continue
        cmp = metric_comparison(run, mono, study)
        rows.append(
            {
                **head,
                "status": "ok",
                "t_end_s": float(run["t_s"].iloc[-1]),
                **cmp,
                "passed": bool(
                    cmp["max_metric_diff_pct"] <= CLOSEDLOOP_TOLERANCE_PCT and abs(run["t_s"].iloc[-1] - t_stop) < 1e-9
                ),
                "wall_time_s": time.perf_counter() - wall,
            }
        )
    return rows


def libcosim_pair_row(
    study: Study, plant: Path, controller: Path, variant: str, mono: pd.DataFrame, step_s: float = LIBCOSIM_STEP_S
) -> dict:
    """Plant + controller FMUs in libcosim against the monolithic run."""
    head = {
        "fmu": f"{Path(plant).name} + {Path(controller).name}",
        "variant": variant,
        "importer": "libcosim",
        "step_s": step_s,
    }
    if Fmu.open(controller).on_board:
        return {**head, "status": LIBCOSIM_BOARD_PAIR}
    wall = time.perf_counter()
    try:
        run = libcosim.plant_controller(plant, controller, variant, step_s, study.simulation.t_stop_s)
    except Exception as exc:
        return {**head, "status": f"failed: {type(exc).__name__}: {exc}", "passed": False}
    cmp = metric_comparison(run, mono, study)
    return {
        **head,
        "status": "ok",
        "t_end_s": float(run["t_s"].iloc[-1]),
        **cmp,
        "passed": bool(cmp["max_metric_diff_pct"] <= LIBCOSIM_TOLERANCE_PCT),
        "wall_time_s": time.perf_counter() - wall,
    }
