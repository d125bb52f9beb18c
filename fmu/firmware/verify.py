"""``pm3rrr codegen --verify``: the written modules checked in the engine's loop, on a target and under
emulation, with the figures docs/codegen.md reports.

Per variant and board (the study's board and, where it differs, the same board without delay, each
at the study's rate and at :data:`OTHER_RATE_HZ`; the module of another board is written into
``<out>/verify/<board>/``, its law and glue the same files):

* software in the loop (:mod:`.sil`), twice in double: with the Newton start the engine's board
  uses (the plant's pose: the module must give the engine's torque to :data:`TORQUE_BOUND` and its
  metrics to :data:`METRIC_BOUND`) and with the module's own (as on a drive; reported); in float
  once, the metrics beside the engine's double run and whether the loop stays stable;
* the Cortex-M build of the study's board's module: code size, static RAM, the worst-case stack;
* the ARM Linux build under qemu-user on the readings of the study's board's run, against the
  host build: bit for bit, or the largest difference.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pandas as pd

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.run.batch import compile_study

from . import emulation, sil
from .export import WrittenModule, write_module
from .readme import readme
from .toolchain import (
    ARM_LINUX_COMPILER,
    CORTEX_M_COMPILER,
    HOST_COMPILER,
    QEMU_ARM,
    ToolchainError,
    compiler_version,
    cortex_m_figures,
    missing_reason,
)

OTHER_RATE_HZ = 10000.0
TORQUE_BOUND = 1e-12  # relative to the torque's size, at every instant
METRIC_BOUND = 1e-10  # relative, every metric
#: the host's libm chooses FMA variants of sin, cos, ... at run time; without them it runs the code
#: an ARM libm runs (glibc's tunables)
GENERIC_LIBM = {"GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX512F"}


@dataclass(frozen=True)
class Board:
    """A board the modules are checked on: the study's, at ``rate_hz`` with ``delay`` samples."""

    rate_hz: float
    delay: int

    @property
    def label(self) -> str:
        return f"{self.rate_hz / 1000:g} kHz, delay {self.delay}"

    @property
    def folder(self) -> str:
        return f"{self.rate_hz:g}hz_delay{self.delay}"

    def of(self, study: Study) -> Study:
        board = study.implementation
        assert board is not None
        changed = board.model_copy(update={"sample_rate_hz": self.rate_hz, "delay_samples": self.delay})
        return study.model_copy(update={"implementation": changed})


def boards_of(study: Study) -> list[Board]:
    """The study's board first, then without delay and at :data:`OTHER_RATE_HZ` (no repeats)."""
    board = study.implementation
    assert board is not None
    rates = list(dict.fromkeys([board.sample_rate_hz, OTHER_RATE_HZ]))
    delays = list(dict.fromkeys([board.delay_samples, 0]))
    return [Board(r, d) for r in rates for d in delays]


@dataclass
class VariantReport:
    """Everything ``--verify`` measured for one variant."""

    variant: str
    real: str
    sil: list[dict] = field(default_factory=list)  # per board and Newton start
    metrics: list[dict] = field(default_factory=list)  # float: per board and metric, the relative change
    target: dict | None = None
    emulation: dict | None = None
    skipped: list[str] = field(default_factory=list)
    passed: bool = True


def _sil_row(c: sil.Comparison, newton_start: str) -> dict:
    return {
        "board": c.board,
        "newton_start": newton_start,
        "status": c.status,
        "torque_rel": c.torque_rel,
        "law_torque_rel": c.law_torque_rel,
        "metric_rel": c.metric_rel,
        "columns_rel": max(c.columns_rel.values(), default=float("nan")),
        "stable_engine": c.stable_engine,
        "stable_module": c.stable_module,
        "growth_engine": c.growth_engine,
        "growth_module": c.growth_module,
    }


def verify_modules(
    study: Study,
    modules: list[WrittenModule],
    out: Path,
    source: str,
    build_dir: Path,
    say: Callable[[str], None] = print,
) -> list[VariantReport]:
    """Check ``modules`` (written by :func:`~.export.write_firmware` into ``out``) and write
    ``out/verification.json`` and each module's README with the results."""
    names = [m.definition.variant for m in modules]
    real = modules[0].definition.real if modules else "double"
    reports = {name: VariantReport(name, real) for name in names}
    frames: dict[str, pd.DataFrame] = {}
    for board in boards_of(study):
        case = board.of(study)
        compile_study(case, names)
        for module in modules:
            name = module.definition.variant
            spec = case.controller(name)
            here = (
                module
                if board == boards_of(study)[0]
                else write_module(case, name, out / "verify" / board.folder, real, source)
            )
            say(f"{name}: software in the loop on the {board.label} board ...")
            theirs = sil.engine_run(case, spec)
            starts = ("engine", "own") if real == "double" else ("engine",)
            for start in starts:
                ours = sil.run_sil(case, spec, here, build_dir, start)
                c = sil.compare_runs(case, spec, board.label, real, ours, theirs)
                row = _sil_row(c, start)
                reports[name].sil.append(row)
                if start == "engine" and real == "double":
                    ok = c.status == "ok" and c.torque_rel <= TORQUE_BOUND and c.metric_rel <= METRIC_BOUND
                    reports[name].passed &= ok
                if start == "engine" and not c.metrics.empty:
                    table = c.metrics.assign(board=board.label)
                    reports[name].metrics += table.drop(columns=["variant"]).to_dict("records")
            if board == boards_of(study)[0] and theirs.frame is not None:
                frames[name] = theirs.frame  # the readings of the engine's run: the recorded sequence
    for module in modules:
        _target_and_emulation(study, module, frames.get(module.definition.variant), build_dir, reports, say)
    atomic_write_bytes(out / "verification.json", json.dumps([asdict(r) for r in reports.values()], indent=1).encode())
    for module in modules:
        report = reports[module.definition.variant]
        text = readme(module.definition, study, source, checked_lines(report))
        atomic_write_bytes(module.folder / "README.md", text.encode())
    return list(reports.values())


def _target_and_emulation(study, module, frame, build_dir, reports, say) -> None:
    defn = module.definition
    report = reports[defn.variant]
    reason = missing_reason(CORTEX_M_COMPILER, "arm-none-eabi-size", "arm-none-eabi-nm")
    if reason:
        report.skipped.append(f"Cortex-M build: {reason}")
    else:
        say(f"{defn.variant}: Cortex-M build ...")
        fig = cortex_m_figures(defn.prefix, defn.real, module.sources(), build_dir / "cortex-m", module.state_bytes())
        report.target = {
            "compiler": compiler_version(CORTEX_M_COMPILER),
            "flags": " ".join(fig.flags),
            "text_bytes": fig.text_bytes,
            "data_bytes": fig.data_bytes,
            "bss_bytes": fig.bss_bytes,
            "state_bytes": fig.state_bytes,
            "stack_bytes": fig.stack_bytes,
            "undefined": list(fig.undefined),
            "warnings": fig.warnings,
        }
        report.passed &= not fig.warnings.strip()
    reason = missing_reason(ARM_LINUX_COMPILER, QEMU_ARM, HOST_COMPILER)
    if reason or frame is None:
        report.skipped.append(f"qemu-user run: {reason or 'no run of the study board to record'}")
        return
    say(f"{defn.variant}: the ARM build under qemu-arm ...")
    inputs = emulation.recorded_inputs(frame, study, defn)
    try:
        arm = emulation.run_sequence(module, inputs, build_dir / "emulation", "arm")
        host = emulation.run_sequence(module, inputs, build_dir / "emulation", "host")
        generic = emulation.run_sequence(module, inputs, build_dir / "emulation", "host", env=GENERIC_LIBM)
    except ToolchainError as exc:
        report.skipped.append(f"qemu-user run: {exc}")
        return
    differ, rel = emulation.bit_differences(arm, host)
    differ_generic, rel_generic = emulation.bit_differences(arm, generic)
    report.emulation = {
        "steps": len(inputs),
        "outputs": int(arm.outputs.size + arm.status.size),
        "differing_default_libm": differ,
        "largest_rel_default_libm": rel,
        "differing_generic_libm": differ_generic,
        "largest_rel_generic_libm": rel_generic,
        "arm": arm.how,
        "host_env": GENERIC_LIBM["GLIBC_TUNABLES"],
    }


def checked_lines(report: VariantReport) -> list[str]:
    """The README's "How it was checked" section for one variant."""
    lines = [
        "Measured by `pm3rrr codegen --verify` on this machine (docs/codegen.md says what each check is).",
        "",
        "Software in the loop (pm3rrr's own board run, this module's C in the board's place; relative to each "
        "signal's size):",
        "",
        "| board | Newton start | torque command, every instant | every metric | stable (engine / module) |",
        "|---|---|---|---|---|",
    ]
    for r in report.sil:
        stable = f"{'yes' if r['stable_engine'] else 'no'} / {'yes' if r['stable_module'] else 'no'}"
        lines.append(
            f"| {r['board']} | {r['newton_start']} | {r['torque_rel']:.2g} | {r['metric_rel']:.2g} | {stable} |"
        )
    if report.target:
        t = report.target
        lines += [
            "",
            f"Cortex-M ({t['compiler']}; `{t['flags']}`): code {t['text_bytes']} B, static data "
            f"{t['data_bytes'] + t['bss_bytes']} B, the state struct {t['state_bytes']} B, the deepest chain of "
            f"frames {t['stack_bytes']} B (plus the math library's; needs {', '.join(t['undefined'])}).",
        ]
    if report.emulation:
        e = report.emulation
        lines += [
            "",
            f"ARM build under qemu-user on the {e['steps']} instants of the study board's run: "
            f"{e['differing_generic_libm']} of {e['outputs']} outputs differ from the host build with glibc's "
            f"generic math functions ({e['host_env']}); {e['differing_default_libm']} differ (largest "
            f"{e['largest_rel_default_libm']:.2g} relative) with the host's default FMA variants.",
        ]
    lines += [f"- not checked: {s}" for s in report.skipped]
    return lines
