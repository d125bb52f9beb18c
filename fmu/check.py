"""`pm3rrr fmu check`: validation, open-loop plant check and the co-simulation check.

1. every FMU passes ``fmpy.validation.validate_fmu``;
2. the plant FMU, open loop under a prescribed torque, matches the Python plant (platform pose),
   in Co-Simulation (own Radau IIA sub-steps) and in Model Exchange (fmpy's CVode);
3. plant + controller FMUs co-simulated through fmpy at several communication steps match the
   monolithic engine run (``study.engine.run_variant``): max trajectory differences and the
   SPEC 6 metrics; a controller on a board (a study with ``implementation:``) is co-simulated at
   its sample period with every signal held, as a board samples and holds, and must reproduce the
   engine's digital run (metrics within :data:`BOARD_METRIC_TOLERANCE_PCT`);
4. other importers (``fmu/importers.py``): every FMU in ``fmpy.simulate_fmu`` at default options,
   plant + controller in libcosim at 1e-5 s, each closed-loop FMU in fmpy CS/ME and libcosim at
   1e-3 s against the engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.model.plant import PlantModel
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.report.tables import to_markdown
from pm3rrr.study.run.engine import run_variant

from . import importers
from .comparison import METRIC_FLOOR_FRACTION, metric_differences, trajectory_differences
from .cosim import Fmu, cosimulate, open_loop_cs, open_loop_me
from .couplings import COSIM_STEPS_S, COUPLINGS, DEFAULT_COUPLINGS  # noqa: F401  (the check's settings)
from .definition import c_identifier
from .study_fmus import identifier_of

OPEN_LOOP_TOLERANCE_M = 1e-6
METRIC_TOLERANCE_PCT = 2.0
#: plant + board FMUs at the sample period against the engine's digital run: 1e-6 relative
BOARD_METRIC_TOLERANCE_PCT = 1e-4
#: what a pair co-simulation cannot reproduce (the closed-loop FMU does): a gauge filter neither FMU
#: holds, and a current loop, whose torque moves between instants while a master holds the plant's
#: input over its step; such a study's pair is skipped, naming the field
PAIRLESS_PARTS = {
    "implementation.gauges.anti_alias_hz": lambda board: board.gauges.anti_alias_hz,
    "implementation.actuators.current_loop_hz": lambda board: board.actuators.current_loop_hz,
}


def pair_unsupported(study: Study) -> str | None:
    """Why plant + board FMUs cannot reproduce the study's digital loop, or None."""
    board = study.implementation
    if board is None:
        return None
    given = [name for name, value in PAIRLESS_PARTS.items() if value(board) is not None]
    if not given:
        return None
    return (
        f"skipped: {', '.join(given)} makes the loop one that the closed-loop FMU reproduces, "
        "not a plant + board co-simulation (a gauge filter is in neither FMU; a current loop's torque moves "
        "between the instants, while a master holds the plant's input over its step)"
    )


def validate_all(paths: list[Path]) -> dict[str, list[str]]:
    """fmpy's validation problems per FMU (empty lists: valid)."""
    return {Path(p).name: validate_fmu(str(p)) for p in paths}


# --- open loop ---------------------------------------------------------------------------------


@dataclass
class TorqueProfile:
    """A torque held constant on a grid of ``hold_s`` [s]: tau_i(t) = a_i sin(2 pi t / T_i + phase_i)."""

    amplitude_nm: tuple[float, float, float] = (20.0, -15.0, 10.0)
    period_s: tuple[float, float, float] = (0.03, 0.02, 0.025)
    phase_rad: tuple[float, float, float] = (0.0, 0.3, 1.2)
    hold_s: float = 1e-3

    def __call__(self, t: float) -> np.ndarray:
        tk = np.floor(t / self.hold_s + 1e-9) * self.hold_s
        return np.array(
            [a * np.sin(2 * np.pi * tk / p + ph) for a, p, ph in zip(self.amplitude_nm, self.period_s, self.phase_rad)]
        )


def python_open_loop(study: Study, torque: TorqueProfile, t_stop: float, sample_s: float) -> tuple:
    """The Python plant under the same held torque, segment by segment (tight tolerances)."""
    plant = PlantModel(study.plant, condition_limit=study.condition_limit)
    x = plant.rest_state(study.trajectory.build().start)
    edges = np.arange(0.0, t_stop + 0.5 * torque.hold_s, torque.hold_s)
    times, poses = [0.0], [x[0:3].copy()]
    per_segment = int(round(torque.hold_s / sample_s))
    for t0, t1 in zip(edges[:-1], edges[1:]):
        tau = torque(t0)
        grid = np.linspace(t0, t1, per_segment + 1)
        sol = solve_ivp(
            lambda t, y, tau=tau: plant.derivative(y, tau),
            (t0, t1),
            x,
            method="Radau",
            t_eval=grid,
            jac=lambda t, y, tau=tau: plant.jacobian(y, tau),
            rtol=1e-11,
            atol=1e-13,
        )
        x = sol.y[:, -1]
        times += list(grid[1:])
        poses += list(sol.y[0:3, 1:].T)
    return np.array(times), np.array(poses)


def open_loop_check(
    study: Study, plant_fmu: Path, t_stop: float = 0.05, cs_step_s: float = 1e-4, torque: TorqueProfile | None = None
) -> pd.DataFrame:
    """Max platform-pose difference of the plant FMU against the Python plant, CS and ME.

    CS: fmi2DoStep at ``cs_step_s``; ME: the FMU's derivatives integrated by scipy's Radau.  The
    torque changes only at multiples of its hold step, so both see exactly the same input."""
    torque = torque or TorqueProfile()
    t_ref, p_ref = python_open_loop(study, torque, t_stop, cs_step_s)
    plant = Fmu.open(plant_fmu)
    t_cs, p_cs = open_loop_cs(plant, torque, t_stop, cs_step_s)
    t_me, p_me = open_loop_me(plant, torque, t_stop, torque.hold_s, cs_step_s)
    rows = []
    for mode, t, poses in (("CoSimulation", t_cs, p_cs), ("ModelExchange", t_me, p_me)):
        if len(t) != len(t_ref) or np.max(np.abs(t - t_ref)) > 1e-12:
            raise RuntimeError(f"{mode}: output times differ from the reference grid")
        diff = np.abs(poses - p_ref).max(axis=0)
        rows.append(
            {
                "mode": mode,
                "step_s": cs_step_s if mode == "CoSimulation" else np.nan,
                "integrator": "FMU Radau IIA sub-steps" if mode == "CoSimulation" else "scipy Radau rtol 1e-11",
                "max_diff_x_m": diff[0],
                "max_diff_y_m": diff[1],
                "max_diff_phi_rad": diff[2],
                "motion_x_m": np.ptp(p_ref[:, 0]),
                "motion_y_m": np.ptp(p_ref[:, 1]),
                "motion_phi_rad": np.ptp(p_ref[:, 2]),
                "passed": bool(max(diff[0], diff[1]) < OPEN_LOOP_TOLERANCE_M),
            }
        )
    return pd.DataFrame(rows)


# --- co-simulation ----------------------------------------------------------------------------


def _run_row(study, plant, controller, name, step, coupling, mono, mono_metrics) -> tuple[dict, pd.DataFrame | None]:
    """One co-simulation against the monolithic run: a summary row and the metric table (the
    column ``metrics_within_2pct``: within 2 %, or for a board within :data:`BOARD_METRIC_TOLERANCE_PCT`)."""
    head = {"variant": name, "coupling": coupling, "step_s": step}
    tolerance = BOARD_METRIC_TOLERANCE_PCT if controller.on_board else METRIC_TOLERANCE_PCT
    try:
        run = cosimulate(
            plant, controller, name, study.simulation.t_stop_s, step, study.output_times(), **COUPLINGS[coupling]
        )
    except FMICallException as exc:  # e.g. the coupled loop went unstable and the FMU refused a step
        return {**head, "status": f"failed: {exc}", "metrics_within_2pct": False}, None
    diffs = metric_differences(study_metrics(run.timeseries, study), mono_metrics)
    diffs.insert(1, "coupling", coupling)
    diffs.insert(2, "step_s", step)
    worst = diffs.loc[diffs["diff_pct"].idxmax()]
    return {
        **head,
        "status": "ok",
        **trajectory_differences(run.timeseries, mono),
        "max_metric_diff_pct": float(worst["diff_pct"]),
        "worst_metric": f"{worst['signal']} {worst['metric']} {worst['direction']}",
        "metrics_within_2pct": bool(worst["diff_pct"] <= tolerance),
        "tolerance_pct": tolerance,
        "wall_time_s": run.wall_time_s,
    }, diffs


def engine_timeseries(study: Study, spec) -> pd.DataFrame:
    """The monolithic engine's time series of one variant (raises if the run failed)."""
    run = run_variant(study, spec)
    if run.status != "ok":
        raise RuntimeError(f"monolithic run of {spec.name} failed: {run.error}")
    return run.timeseries


def cosim_check(
    study: Study,
    fmu_dir: Path,
    variants: list[str] | None = None,
    steps_s: tuple[float, ...] = COSIM_STEPS_S,
    couplings: tuple[str, ...] = DEFAULT_COUPLINGS,
    monolithic=engine_timeseries,
    progress=None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Co-simulate every variant at every step and coupling against the monolithic run.

    ``monolithic(study, spec)`` returns the engine's time series.  Returns (summary table,
    metric-by-metric table)."""
    unknown = set(couplings) - set(COUPLINGS)
    if unknown:
        raise ValueError(f"unknown couplings {sorted(unknown)}; known: {list(COUPLINGS)}")
    plant = Fmu.open(Path(fmu_dir) / "plant.fmu")
    names = variants if variants is not None else [c.name for c in study.controllers]
    summary, metrics = [], []
    for name in names:
        controller = Fmu.open(Path(fmu_dir) / f"{c_identifier(name)}.fmu")
        pairs = [(c, step) for c in couplings for step in steps_s]
        period = controller.sample_period_s
        if controller.on_board and period is not None:  # a board samples and holds: at its period, all held
            skipped = pair_unsupported(study)
            if skipped:
                summary.append({"variant": name, "coupling": "hold", "step_s": period, "status": skipped})
                continue
            pairs = [("hold", period)]
        mono = monolithic(study, study.controller(name))
        mono_metrics = study_metrics(mono, study)
        for coupling, step in pairs:
            if progress:
                progress(name, coupling, step)
            row, diffs = _run_row(study, plant, controller, name, step, coupling, mono, mono_metrics)
            summary.append(row)
            if diffs is not None:
                metrics.append(diffs)
    return pd.DataFrame(summary), pd.concat(metrics, ignore_index=True) if metrics else pd.DataFrame()


# --- the whole check --------------------------------------------------------------------------


@dataclass
class CheckReport:
    validation: dict[str, list[str]]
    open_loop: pd.DataFrame
    cosim: pd.DataFrame
    cosim_metrics: pd.DataFrame
    importers: pd.DataFrame = field(default_factory=pd.DataFrame)  # other importers (fmu/importers.py)

    def verdicts(self) -> dict[str, bool]:
        """The issue's acceptance: valid FMUs, open loop within 1e-6 m, and at the smallest step every
        variant's metrics within 2 % of the monolithic run with the most accurate coupling."""
        out = {
            "validation": all(not p for p in self.validation.values()),
            "open_loop": bool(self.open_loop["passed"].all()),
        }
        run = self.cosim[~self.cosim["status"].str.startswith("skipped")] if len(self.cosim) else self.cosim
        if len(run):
            smallest = run[run["step_s"] == run["step_s"].min()]
            out["cosim_smallest_step"] = bool(smallest.groupby("variant")["metrics_within_2pct"].any().all())
        if len(self.importers):
            imp = self.importers
            defaults = imp[imp["importer"] == "fmpy.simulate_fmu (defaults)"]
            out["fmpy_defaults_start_and_finish"] = bool((defaults["started"] & defaults["finished"]).all())
            others = imp[imp["importer"] != "fmpy.simulate_fmu (defaults)"]
            if "status" in others:  # a skipped run (and why) is reported, not judged
                others = others[~others["status"].fillna("").astype(str).str.startswith("skipped")]
            if len(others):
                out["other_importers_match_engine"] = bool(others["passed"].astype(bool).all())
        return out

    def passed(self) -> bool:
        return all(self.verdicts().values())


def check_arguments(steps_s, couplings) -> None:
    """Reject bad communication steps and couplings before any work (ValueError naming the option)."""
    for step in steps_s:
        if not (np.isfinite(step) and step > 0.0):
            raise ValueError(
                f"--step {step!r}: a communication step must be a positive finite number of seconds, e.g. --step 1e-5"
            )
    unknown = [c for c in couplings if c not in COUPLINGS]
    if unknown:
        raise ValueError(f"--coupling {unknown[0]!r} is unknown. Fix: use one of {list(COUPLINGS)}")


def importer_check(
    study: Study,
    fmu_dir: Path,
    names: list[str],
    monolithic=engine_timeseries,
    progress=None,
    libcosim_variants: list[str] | None = None,
    closed_loop: bool = True,
) -> pd.DataFrame:
    """fmpy.simulate_fmu at defaults on every FMU; libcosim on plant + controller at 1e-5 s; each closed-loop
    FMU in fmpy CS/ME and libcosim at 1e-3 s, against the monolithic run (see fmu/importers.py)."""

    fmu_dir = Path(fmu_dir)
    loops = {n: fmu_dir / f"{identifier_of(study.controller(n))}.fmu" for n in names} if closed_loop else {}
    loops = {n: p for n, p in loops.items() if p.is_file()}  # closed-loop FMUs where they were built
    paths = [fmu_dir / "plant.fmu"] + [fmu_dir / f"{c_identifier(n)}.fmu" for n in names] + list(loops.values())
    rows = []
    for path in paths:
        if progress:
            progress("fmpy defaults", path.name, 0.0)
        rows.append(importers.default_simulation(path))
    pair_variants = names if libcosim_variants is None else libcosim_variants
    for name in names:
        if name not in pair_variants and name not in loops:
            continue
        mono = monolithic(study, study.controller(name))
        if name in pair_variants:
            if progress:
                progress("libcosim", name, importers.LIBCOSIM_STEP_S)
            rows.append(
                importers.libcosim_pair_row(
                    study, fmu_dir / "plant.fmu", fmu_dir / f"{c_identifier(name)}.fmu", name, mono
                )
            )
        if name in loops:
            if progress:
                progress("closed loop", name, importers.CLOSEDLOOP_STEP_S)
            rows += importers.closed_loop_rows(study, loops[name], name, mono)
    return pd.DataFrame(rows)


def run_check(
    study: Study,
    fmu_dir: Path,
    variants: list[str] | None = None,
    steps_s: tuple[float, ...] = COSIM_STEPS_S,
    couplings: tuple[str, ...] = DEFAULT_COUPLINGS,
    progress=None,
    other_importers: bool = True,
    closed_loop: bool = True,
) -> CheckReport:
    """Validation, open loop, co-simulation and (``other_importers``) the importer checks of the FMUs
    in ``fmu_dir`` (closed-loop FMUs where they were built)."""

    check_arguments(steps_s, couplings)
    names = variants if variants is not None else [c.name for c in study.controllers]
    paths = [Path(fmu_dir) / "plant.fmu"] + [Path(fmu_dir) / f"{c_identifier(n)}.fmu" for n in names]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"missing FMUs {missing}; build them with `pm3rrr fmu build`")
    loops = [Path(fmu_dir) / f"{identifier_of(study.controller(n))}.fmu" for n in names] if closed_loop else []
    validation = validate_all(paths + [p for p in loops if p.is_file()])
    if progress:
        progress("open loop", "", 0.0)
    open_loop = open_loop_check(study, paths[0])
    runs: dict[str, pd.DataFrame] = {}  # one monolithic run per variant serves both checks

    def monolithic(study_, spec):
        if spec.name not in runs:
            runs[spec.name] = engine_timeseries(study_, spec)
        return runs[spec.name]

    cosim, metrics = cosim_check(study, fmu_dir, names, steps_s, couplings, monolithic=monolithic, progress=progress)
    imp = (
        importer_check(study, fmu_dir, names, monolithic=monolithic, progress=progress, closed_loop=closed_loop)
        if other_importers
        else pd.DataFrame()
    )
    return CheckReport(validation, open_loop, cosim, metrics, imp)


def write_check(report: CheckReport, out_dir: Path, study: Study) -> list[Path]:
    """cosim_check.parquet/.md, cosim_metrics.parquet and openloop_check.parquet in ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "cosim_check.parquet": report.cosim,
        "cosim_metrics.parquet": report.cosim_metrics,
        "openloop_check.parquet": report.open_loop,
    }
    if len(report.importers):
        files["importer_check.parquet"] = report.importers
    for name, frame in files.items():
        frame.to_parquet(out_dir / name, index=False)
    md = [f"# FMU check of study `{study.name}`", "", "## Validation (fmpy.validation.validate_fmu)", ""]
    md += [
        f"- {name}: {'no problems' if not problems else '; '.join(problems)}"
        for name, problems in report.validation.items()
    ]
    md += [
        "",
        f"## Plant FMU open loop against the Python plant (tolerance {OPEN_LOOP_TOLERANCE_M:g} m)",
        "",
        to_markdown(report.open_loop, 3) + "\n",
        "## Co-simulation against the monolithic engine",
        "",
        "Plant and controller FMUs coupled through fmpy (FMU2Slave) at each communication step; "
        "differences are the maxima over the output grid, metric differences are relative to the "
        f"monolithic metric (or to {METRIC_FLOOR_FRACTION:g} of the largest metric of that signal and unit "
        "when smaller). Couplings: `hold` = zero-order hold of all signals; `sensor_derivatives` = the "
        "plant's exact sensor derivatives passed as FMI input derivatives, torque held; "
        "`extrapolated_torque` = as before and the torque extrapolated from its last two values.",
        "",
        to_markdown(report.cosim, 3) + "\n",
    ]
    if len(report.importers):
        md += [
            "## Other importers",
            "",
            "`fmpy.simulate_fmu` with no options on every FMU; DNV libcosim (libcosimpy) on plant + controller "
            "at 1e-5 s; each closed-loop FMU in fmpy (CS at 1e-3 s, ME with CVode) and libcosim at 1e-3 s. "
            "Metric differences on the FMU run's sample times (`max_metric_diff_pct`) and against the engine's "
            "full output grid (`max_metric_diff_full_grid_pct`, includes the coarser sampling).",
            "",
            to_markdown(report.importers, 3) + "\n",
        ]
    md += ["## Verdicts", ""]
    md += [f"- {k}: {'pass' if v else 'FAIL'}" for k, v in report.verdicts().items()]
    (out_dir / "cosim_check.md").write_text("\n".join(md) + "\n")
    return [out_dir / n for n in files] + [out_dir / "cosim_check.md"]
