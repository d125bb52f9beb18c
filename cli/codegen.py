"""`pm3rrr codegen`: the board controller of each variant as a C99 firmware module (docs/codegen.md)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.markup import escape
from rich.table import Table

from .common import console, fail, study_or_exit

REALS = ("double", "float")


def codegen(
    study_file: Path = typer.Argument(..., help="The study file (YAML) with an implementation: section."),
    variant: list[str] = typer.Option(
        None, "--variant", help="Only this controller variant (repeatable; default: every variant of the study)."
    ),
    out: Path = typer.Option(
        None, "--out", help="The folder of the modules, one subfolder per variant (default: results/STUDY/firmware)."
    ),
    real: str = typer.Option("double", "--real", help="The arithmetic of the module: double or float (float32)."),
    verify: bool = typer.Option(
        False,
        "--verify",
        help="Also check each module: in pm3rrr's own board loop in place of the board (software in the loop), "
        "on the study's board and without delay, at its rate and at 10 kHz; built for a Cortex-M "
        "(arm-none-eabi-gcc); its ARM Linux build under qemu-arm on a recorded run. Minutes: see docs/codegen.md.",
    ),
) -> None:
    """Write the board controller of each variant as a self-contained C99 module: init, and step once
    per sample over the raw readings (encoder counts, ADC codes), computing what `pm3rrr run`'s board
    computes at an instant, in the same order and with the same operations.

    Each variant's folder holds VARIANT_controller.h/.c (the law and the glue), VARIANT_params.c (the
    study's numbers) and a README with the units of every input and output. --verify writes
    verification.json beside them and the results into each README, and exits 1 if the double
    module's torque differs from the engine's by more than 1e-12 of its size at an instant or a
    metric by more than 1e-10 (with the engine's Newton start)."""
    from pm3rrr.fmu.firmware.export import default_out_dir
    from pm3rrr.fmu.firmware.generate import generate
    from pm3rrr.study.definitions.study import StudyError

    if real not in REALS:
        fail(f"--real {real!r}: use double or float")
    study = study_or_exit(study_file)
    out = out or default_out_dir(study, real)
    try:
        done = generate(study, variant or None, out, real, str(study_file), verify, say=_say)
    except StudyError as exc:
        fail(escape(str(exc)))
    for m in done.modules:
        console.print(f"wrote {m.folder}/ ({', '.join(p.name for p in m.files)})", highlight=False)
    if not done.reports:
        return
    _tables(done.reports)
    console.print(f"wrote {out / 'verification.json'} and the checks into each README", highlight=False)
    if not done.passed:
        fail("a module did not reproduce the engine's board run (see the table)", code=1)


def _say(text: str) -> None:
    console.print(text, highlight=False)


def _tables(reports) -> None:
    table = Table(title="software in the loop (relative to each signal's size)")
    for col in ("variant", "board", "Newton start", "torque, every instant", "metrics", "stable (engine/module)"):
        table.add_column(col)
    for r in reports:
        for row in r.sil:
            stable = f"{'yes' if row['stable_engine'] else 'no'}/{'yes' if row['stable_module'] else 'no'}"
            table.add_row(
                r.variant,
                row["board"],
                row["newton_start"],
                f"{row['torque_rel']:.2g}",
                f"{row['metric_rel']:.2g}",
                stable,
            )
    console.print(table)
    target = Table(title="Cortex-M build and the ARM build under qemu-arm")
    for col in ("variant", "code [B]", "state [B]", "stack [B]", "qemu vs host (generic libm)", "(default libm)"):
        target.add_column(col)
    for r in reports:
        t, e = r.target or {}, r.emulation or {}
        target.add_row(
            r.variant,
            str(t.get("text_bytes", "-")),
            str(t.get("state_bytes", "-")),
            str(t.get("stack_bytes", "-")),
            f"{e['differing_generic_libm']} of {e['outputs']} differ" if e else "-",
            f"{e['differing_default_libm']} differ, {e['largest_rel_default_libm']:.2g}" if e else "-",
        )
    console.print(target)
    for r in reports:
        for reason in r.skipped:
            console.print(f"[yellow]{r.variant}: not checked:[/] {escape(reason)}")
