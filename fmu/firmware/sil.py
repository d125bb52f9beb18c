"""Software in the loop: the engine's own board run with the firmware module's C in the board's place.

The loop is the study's sampled-data loop exactly as ``pm3rrr run`` integrates it (the compiled
plant, the engine's compiled Radau IIA ending a step at every instant), except that the board's
update calls, at each instant, a C function ``pm3fw_sil_step`` where the board's own
:func:`~pm3rrr.study.control.board.controller_step` was: the simulated sensors around it give the
encoder counts and the ADC codes, the function converts them to the module's ``int32_t`` inputs,
calls the module's ``step`` (the files ``pm3rrr codegen`` wrote, compiled from source) on a state
holding the loop's memory cells, and returns the module's next memory and outputs; the drives, the
held outputs and the ground truth are the board's as ever.  The module runs on its own: the rigid
FK's Newton start is its own last pose (the engine's board starts from the plant's pose), it reads
no true rate nor curvature rate, and its parameters are the values it was written with (each
checked at every instant to equal the loop's, bit for bit in double).

:func:`compare_runs` sets the run beside the engine's own: the torque command at every instant
(the output grid is at least as fine as the sample period in the checked studies, and a row holds
the last instant's command) and every metric of the study.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import pandas as pd

from pm3rrr.study.control.board import STEP_OUTPUTS, board_system, controller_step
from pm3rrr.study.control.closedloop import closed_loop_system
from pm3rrr.study.control.controller import controller_system
from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.model.kinematics import Kinematics, KinematicsError
from pm3rrr.study.output.metrics import study_metrics, window_envelopes
from pm3rrr.study.run.engine import prepare_variant, run_variant, sample_timeseries, solve_loop
from pm3rrr.study.systems.ccode import function_sources
from pm3rrr.study.systems.connect import connect
from pm3rrr.study.systems.native import METHOD, CompiledFunction
from pm3rrr.study.systems.solver import SolverFailure
from pm3rrr.study.systems.system import BoundSystem

from .definition import FirmwareDefinition
from .export import WrittenModule
from .toolchain import EXACT, HOST_COMPILER, OPTIMISATION, STRICT_WARNINGS, ToolchainError, compile_all, link

SIL_SYMBOL = "pm3fw_sil_step"
#: the loop's own C (the plant's sensors, the drives): compiled as the engine compiles its loops
LOOP_FLAGS = ("-O1", "-ffp-contract=off", "-fPIC")
#: the module: as a user builds it, position-independent for the shared library
MODULE_FLAGS = (*STRICT_WARNINGS, *EXACT, OPTIMISATION, "-fPIC")
#: columns the module cannot give (the simulation's truth; bs's X_f2, from the true curvature rate)
NOT_FROM_THE_MODULE = ("xf2_true",)


def _stand_in(step: ca.Function) -> ca.Function:
    """A function of ``step``'s signature the loop calls by name (its C is the module's adapter)."""
    args = step.sx_in()
    return ca.Function(SIL_SYMBOL, args, step.call(args), step.name_in(), step.name_out(), {"never_inline": True})


def sil_loop(study: Study, spec: ControllerSpec) -> BoundSystem:
    """The study's sampled-data loop of ``spec`` with the board's controller a call of
    :data:`SIL_SYMBOL` (same parts, wires, parameters and memory)."""
    loop = closed_loop_system(study, spec)
    assert loop.system.parts is not None and loop.system.wires is not None
    controller = controller_system(study, spec).system
    board = board_system(study, spec, step=_stand_in(controller_step(controller, spec.kind)))
    parts = {**loop.system.parts, "controller": board.system}
    return BoundSystem(connect(f"{loop.system.name}_sil", parts, loop.system.wires), loop.values)


def _adapter(defn: FirmwareDefinition, board_names: list[str], newton_start: str) -> str:
    """The C of :data:`SIL_SYMBOL` for module ``defn``: CasADi's calling convention around ``step``."""
    P = defn.prefix
    index = {name: k for k, name in enumerate(board_names)}
    period = index["board_sample_period_s"]
    checks = []
    for f in defn.parameters:
        for j, s in enumerate(f.signals):
            value = f"q.{f.name}[{j}]" if f.size > 1 else f"q.{f.name}"
            checks.append(f"  if ({value} != ({P}_real)p[{index[s.name]}]) return 2;")
    outputs = {port.name for port in defn.outputs}
    scatter = []
    for o, port in enumerate(STEP_OUTPUTS, 1):
        for i in range(port.size):
            value = f"(double)out.{port.name}[{i}]" if port.name in outputs else "0.0"
            scatter.append(f"  if (res[{o}]) res[{o}][{i}] = {value};")
    memory = [f"  s.memory[{k}] = ({P}_real)arg[6][{k}];" for k in range(defn.n_memory)]
    if newton_start == "engine":  # the engine's board starts Newton from the plant's pose
        eta, started = defn.memory_offset("eta"), defn.memory_offset("started")
        memory += [f"  if (s.memory[{started}] > 0) s.memory[{eta + i}] = ({P}_real)arg[5][{i}];" for i in range(3)]
    memory_next = [f"  if (res[0]) res[0][{k}] = (double)s.memory[{k}];" for k in range(defn.n_memory)]
    sizes = [(0, defn.n_memory), *((o, port.size) for o, port in enumerate(STEP_OUTPUTS, 1))]
    return "\n".join(
        [
            "/* software in the loop: the board's controller step as the firmware module (generated by pm3rrr) */",
            "#include <math.h>",
            "#include <stdint.h>",
            f'#include "{P}_controller.h"',
            "",
            "/* 0, or why the instant cannot be given to the module (then every result is NaN: the loop's",
            " * integrator stops at once, its memory update not finite; the call of a function from the loop's",
            " * C does not look at its return value) */",
            "static int sil_step(const double **arg, double **res) {",
            f"  {P}_state s;",
            f"  {P}_inputs in;",
            f"  {P}_outputs out;",
            f"  {P}_params q;",
            "  const double *p = arg[7];",
            "  double k, c;",
            "  int i;",
            f"  if ({P}_init(&s, 0) != 0) return 1;",
            f"  {P}_default_params(&q); /* the numbers the module was written with: the loop's, bit for bit */",
            *checks,
            *memory,
            f"  k = floor(arg[0][0] / p[{period}] + 0.5);",
            "  /* t = k T (the run's last instant may sit at t_stop, a rounding of the output grid off) */",
            f"  if (k < 0 || k > 4294967295.0 || fabs(k * p[{period}] - arg[0][0]) > 1e-12 * arg[0][0]) return 3;",
            "  in.sample_index = (uint32_t)k;",
            "  for (i = 0; i < 3; ++i) {",
            "    c = arg[1][i];",
            "    if (c != floor(c) || fabs(c) > 2147483647.0) return 4;",
            "    in.encoder_counts[i] = (int32_t)c;",
            "    c = arg[2][i];",
            "    if (c != floor(c) || fabs(c) > 2147483647.0) return 5;",
            "    in.adc_codes[i] = (int32_t)c;",
            "  }",
            f"  (void){P}_step(&s, &in, &out);",
            *memory_next,
            *scatter,
            "  return 0;",
            "}",
            "",
            f"int {SIL_SYMBOL}(const double **arg, double **res, long long int *iw, double *w, int mem) {{",
            "  int status = sil_step(arg, res), i;",
            "  (void)iw; (void)w; (void)mem;",
            "  if (status) {",
            *[f"    if (res[{o}]) for (i = 0; i < {n}; ++i) res[{o}][i] = NAN;" for o, n in sizes],
            "  }",
            "  return status;",
            "}",
            "",
            f"int {SIL_SYMBOL}_work(long long int *sz_arg, long long int *sz_res, long long int *sz_iw, "
            "long long int *sz_w) {",
            f"  if (sz_arg) *sz_arg = 8; if (sz_res) *sz_res = {1 + len(STEP_OUTPUTS)};",
            "  if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0;",
            "  return 0;",
            "}",
            "",
        ]
    )


def _write_once(folder: Path, stem: str, text: str) -> Path:
    """``text`` in ``folder/<stem>-<its hash>.c`` (written once)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:16]}.c"
    if not path.exists():
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return path


_LOOP_SOURCES: dict[str, tuple[str, list[str]]] = {}


def _loop_sources(loop: BoundSystem) -> tuple[str, list[str]]:
    """The SIL loop's update as C (its symbol, its files' texts); built once per process per loop."""
    key = loop.system.digest()
    if key not in _LOOP_SOURCES:
        update = loop.system.functions["update"]
        sx = update.expand(update.name(), {"cse": True})
        _LOOP_SOURCES[key] = (sx.name(), function_sources(sx, sx.name(), files=2))
    return _LOOP_SOURCES[key]


def sil_library(
    study: Study, spec: ControllerSpec, module: WrittenModule, build_dir: Path, newton_start: str = "own"
) -> CompiledFunction:
    """The SIL loop's update compiled with ``module``'s files: the function the integrator calls."""
    loop = sil_loop(study, spec)
    symbol, texts = _loop_sources(loop)
    header = tuple(module.folder.glob("*.h"))
    assert loop.system.parts is not None
    board_names = loop.system.parts["controller"].parameter_names
    adapter = _write_once(
        build_dir / "adapter", f"sil_{module.definition.prefix}", _adapter(module.definition, board_names, newton_start)
    )
    jobs: list[tuple[str, tuple[str, ...], Path, Path, tuple[Path, ...]]] = [
        (HOST_COMPILER, LOOP_FLAGS, _write_once(build_dir / "loop", f"{symbol}_{k}", t), build_dir / "loop", ())
        for k, t in enumerate(texts)
    ]
    jobs += [(HOST_COMPILER, MODULE_FLAGS, src, build_dir / "module", header) for src in module.sources()]
    jobs.append((HOST_COMPILER, (*EXACT, "-O1", "-fPIC"), adapter, build_dir / "adapter", header))
    objects = compile_all(jobs)
    for built in objects:
        if built.path.parent.name == "module" and built.warnings.strip():
            raise ToolchainError(f"{built.path.name} compiled with warnings:\n{built.warnings[:2000]}")
    digest = hashlib.sha256(b"".join(o.path.name.encode() for o in objects)).hexdigest()[:16]
    library = build_dir / f"sil_{module.definition.prefix}_{digest}.so"
    if not library.exists():
        link(HOST_COMPILER, ("-shared",), [o.path for o in objects], library)
    return CompiledFunction(library, symbol)


@dataclass
class LoopRun:
    """One run of the loop: its time series (None if it failed), why it failed, its metrics."""

    status: str
    frame: pd.DataFrame | None
    error: str | None = None
    metrics: pd.DataFrame | None = None


def run_sil(
    study: Study, spec: ControllerSpec, module: WrittenModule, build_dir: Path, newton_start: str = "own"
) -> LoopRun:
    """The study's board run of ``spec`` with ``module`` in the board's place (the engine's loop must be
    compiled: ``pm3rrr compile``)."""
    loop, _ = prepare_variant(study, spec)
    if "update" not in loop.native:
        raise RuntimeError(f"the loop of {spec.name} is not compiled: run `pm3rrr compile` first")
    sil = copy.copy(loop)
    sil.native = {**loop.native, "update": sil_library(study, spec, module, build_dir, newton_start)}
    kinematics = Kinematics(study.plant.derived(), condition_limit=study.condition_limit)
    try:
        traj = solve_loop(study, sil, study.output_times(), METHOD, None, study.implementation.sample_period_s)
        frame = sample_timeseries(sil, kinematics, spec, traj.t, traj.x, traj.d)
    except (SolverFailure, KinematicsError) as exc:
        return LoopRun("failed", None, str(exc))
    return LoopRun("ok", frame, metrics=study_metrics(frame, study))


def engine_run(study: Study, spec: ControllerSpec) -> LoopRun:
    """The engine's own board run of ``spec`` (``pm3rrr run``'s)."""
    run = run_variant(study, spec)
    if run.status != "ok" or run.timeseries is None:
        return LoopRun("failed", None, run.error)
    return LoopRun("ok", run.timeseries, metrics=study_metrics(run.timeseries, study))


def stable(frame: pd.DataFrame | None, study: Study, windows: int = 4) -> tuple[bool, float]:
    """Whether the elastic translation's envelope after the move decays: its maximum in the last of
    ``windows`` windows of the time after the move is at most that in the first (the sweeps'
    ``window_growth``, docs/sweeps.md), and that ratio; a failed run is unstable."""
    if frame is None:
        return False, float("inf")
    t_d, t_stop = study.trajectory.duration_s, study.simulation.t_stop_s
    if t_stop <= t_d:
        return True, float("nan")  # no time after the move to judge: it ran
    envelopes = window_envelopes(frame, t_d, (t_stop - t_d) / windows)
    ratio = float(envelopes[-1] / envelopes[0]) if envelopes[0] > 0 else float("inf")
    return ratio <= 1.0, ratio


@dataclass
class Comparison:
    """The module's loop beside the engine's own on one board."""

    variant: str
    board: str
    real: str
    torque_rel: float  # max over instants and joints of |command - engine's| / max |engine's command|
    law_torque_rel: float  # the same for the law's torque before the limit
    metric_rel: float  # max over the study's metrics of |value - engine's| / |engine's|
    metrics: pd.DataFrame  # per metric: engine, module, relative change
    stable_engine: bool
    stable_module: bool
    growth_engine: float
    growth_module: float
    status: str  # "ok" | the module's run failed (why)
    columns_rel: dict[str, float] = field(default_factory=dict)


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    size = float(np.max(np.abs(b))) if b.size else 0.0
    diff = float(np.max(np.abs(a - b))) if b.size else 0.0
    return diff / size if size > 0 else diff


def compare_runs(
    study: Study, spec: ControllerSpec, board: str, real: str, ours: LoopRun, theirs: LoopRun
) -> Comparison:
    """:class:`Comparison` of the module's run ``ours`` with the engine's ``theirs``."""
    stable_e, growth_e = stable(theirs.frame, study)
    stable_m, growth_m = stable(ours.frame, study)
    if ours.frame is None or theirs.frame is None:
        empty = pd.DataFrame()
        status = "ok" if ours.frame is not None else f"the module's run failed: {ours.error}"
        if theirs.frame is None:
            status += f"; the engine's run failed: {theirs.error}"
        nan = float("nan")
        return Comparison(spec.name, board, real, nan, nan, nan, empty, stable_e, stable_m, growth_e, growth_m, status)
    a, b = ours.frame, theirs.frame
    commands = [f"tau_command{i}_nm" for i in (1, 2, 3)]
    laws = [f"tau_law{i}_nm" for i in (1, 2, 3)]
    columns = {}
    for col in b.columns:
        if col in ("variant", "t_s") or any(col.startswith(n) for n in NOT_FROM_THE_MODULE) or b[col].dtype == object:
            continue
        if not np.all(np.isfinite(b[col].to_numpy())):
            continue  # bs's X_f2 estimate is NaN-free only where the module gives it
        columns[col] = _relative(a[col].to_numpy(float), b[col].to_numpy(float))
    keys = ["signal", "metric", "direction"]
    both = theirs.metrics.merge(ours.metrics, on=["variant", *keys], suffixes=("_engine", "_module"))  # type: ignore[union-attr]
    both = both[["variant", *keys, "unit_engine", "value_engine", "value_module"]].rename(
        columns={"unit_engine": "unit"}
    )
    scale = np.abs(both["value_engine"].to_numpy(float))
    change = np.abs(both["value_module"].to_numpy(float) - both["value_engine"].to_numpy(float))
    both["relative_change"] = np.where(scale > 0, change / np.where(scale > 0, scale, 1.0), change)
    return Comparison(
        spec.name,
        board,
        real,
        _relative(a[commands].to_numpy(float), b[commands].to_numpy(float)),
        _relative(a[laws].to_numpy(float), b[laws].to_numpy(float)),
        float(both["relative_change"].max()),
        both,
        stable_e,
        stable_m,
        growth_e,
        growth_m,
        "ok",
        columns,
    )
