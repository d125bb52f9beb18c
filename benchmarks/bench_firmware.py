"""Benchmark: the cost of one ``step`` of each generated firmware module, against the board's period.

Per variant of the study (default configs/digital.yaml) and per arithmetic (double, float):

* ns per step on this host: the median of 10^6 calls, each timed with clock_gettime by a C driver
  that feeds the module the readings of the study's board run (recorded from the engine's run,
  re-initialising at the end of the run's instants, outside the timed call); beside it, in the same
  run, the baseline: the same loop around an empty function (the timer and the loop);
* instructions per step counted by valgrind's callgrind (only inside ``step``, over the run's
  instants), and by ``perf stat`` where the kernel lets it count (per step, the loop included);
* ARM instructions per step: the module's ARM Linux build (arm-linux-gnueabihf, -O2, the libm of
  armhf glibc) run by qemu-arm one instruction per block with its execution trace, the trace
  lines of 20 steps less those of 10, over 10 (a proxy for a Cortex-A/M core's work: cycles
  per instruction differ by core and by operation, a double division takes tens);
* the operation count of the generated code (the law's SX instructions by kind);
* the 250 us period of a 4 kHz board, and the share of it one step takes here.

It prints the CPU model, the load average, and the CPU-seconds of this process and of every process
it starts (compilers, drivers, valgrind, perf) beside the wall time.

    .venv/bin/python benchmarks/bench_firmware.py [configs/digital.yaml] [--variant NAME ...]
        [--real double --real float] [--calls 1000000]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import tempfile
import time
from collections import Counter
from pathlib import Path

import casadi as ca
import numpy as np

from pm3rrr.fmu.firmware import emulation, sil
from pm3rrr.fmu.firmware.export import WrittenModule, write_firmware
from pm3rrr.fmu.firmware.toolchain import (
    ARM_LINUX_COMPILER,
    EXACT,
    HOST_COMPILER,
    OPTIMISATION,
    QEMU_ARM,
    STRICT_WARNINGS,
    compile_object,
    link,
    missing_reason,
)
from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.run.batch import compile_study

PERIOD_4KHZ_S = 250e-6

TIMER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include <time.h>
#include "PREFIX_controller.h"
static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}
static int compare(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}
__attribute__((noinline)) static uint32_t empty(PREFIX_state *s, const PREFIX_inputs *in, PREFIX_outputs *out) {
  __asm__ volatile("" : : "r"(s), "r"(in), "r"(out) : "memory");
  return 0u;
}
int main(int argc, char **argv) {
  static PREFIX_state s;
  PREFIX_inputs x;
  PREFIX_outputs y;
  int32_t *r;
  long n, calls, i, k, j;
  double *spent, t0, sink = 0;
  int which;
  FILE *in;
  if (argc != 4) return 2;
  calls = atol(argv[2]);
  which = atoi(argv[3]); /* 1: step, 0: the empty baseline */
  in = fopen(argv[1], "rb");
  if (!in) return 2;
  fseek(in, 0, SEEK_END);
  n = ftell(in) / (7 * (long)sizeof(int32_t));
  fseek(in, 0, SEEK_SET);
  r = malloc((size_t)n * 7 * sizeof(int32_t));
  spent = malloc((size_t)calls * sizeof(double));
  if (!r || !spent || fread(r, sizeof(int32_t), (size_t)n * 7, in) != (size_t)n * 7) return 3;
  for (i = 0, k = n; i < calls; ++i, ++k) {
    if (k == n) { k = 0; if (PREFIX_init(&s, 0) != 0) return 4; }
    x.sample_index = (uint32_t)r[7 * k];
    for (j = 0; j < 3; ++j) { x.encoder_counts[j] = r[7 * k + 1 + j]; x.adc_codes[j] = r[7 * k + 4 + j]; }
    t0 = now_ns();
    if (which) PREFIX_step(&s, &x, &y); else empty(&s, &x, &y);
    spent[i] = now_ns() - t0;
    sink += y.command[0];
  }
  qsort(spent, (size_t)calls, sizeof(double), compare);
  printf("%.1f %.1f %.1f %g\n", spent[calls / 2], spent[calls / 10], spent[calls * 9 / 10], sink);
  return 0;
}
"""


class Children:
    """CPU-seconds of the processes this benchmark starts."""

    def __init__(self) -> None:
        self.start = self._now()

    @staticmethod
    def _now() -> float:
        u = resource.getrusage(resource.RUSAGE_CHILDREN)
        return u.ru_utime + u.ru_stime

    def seconds(self) -> float:
        return self._now() - self.start


def cpu_model() -> str:
    text = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    found = re.search(r"model name\s*:\s*(.+)", text)
    return found.group(1).strip() if found else "unknown"


def timing_program(module: WrittenModule, build: Path) -> Path:
    prefix = module.definition.prefix
    folder = build / f"timer-{module.definition.real}"
    folder.mkdir(parents=True, exist_ok=True)
    driver = folder / f"timer_{prefix}.c"
    driver.write_text(TIMER.replace("PREFIX", prefix))
    header = tuple(module.folder.glob("*.h"))
    flags = (*STRICT_WARNINGS, *EXACT, OPTIMISATION)
    objects = [compile_object(HOST_COMPILER, flags, src, folder, header).path for src in module.sources()]
    objects.append(compile_object(HOST_COMPILER, ("-O2", "-std=gnu99"), driver, folder, header).path)
    return link(HOST_COMPILER, (), objects, folder / f"timer_{prefix}")


def callgrind_per_step(program: Path, records: Path, prefix: str, steps: int) -> float | None:
    """Instructions per call of ``<prefix>_step`` (callgrind, collecting inside it only)."""
    if shutil.which("valgrind") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", f"--toggle-collect={prefix}_step"]
        subprocess.run([*cmd, str(program), str(records), str(steps), "1"], capture_output=True, check=True)
        totals = re.search(r"^(?:summary|totals):\s*(\d+)", out.read_text(), re.M)
    return int(totals.group(1)) / steps if totals else None


def perf_per_step(program: Path, records: Path, steps: int) -> float | None:
    """Instructions per loop iteration by ``perf stat`` (step and the loop around it), or None where
    perf cannot count here."""
    if shutil.which("perf") is None:
        return None
    counts = []
    for which in ("1", "0"):
        cmd = ["perf", "stat", "-x,", "-e", "instructions:u", str(program), str(records), str(steps), which]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        found = re.search(r"^(\d+),,instructions", proc.stderr, re.M)
        if proc.returncode != 0 or not found:
            return None
        counts.append(int(found.group(1)))
    return (counts[0] - counts[1]) / steps  # less the same loop around the empty function


def arm_instructions_per_step(module: WrittenModule, inputs: np.ndarray, build: Path) -> float | None:
    """Instructions per step of the ARM build under qemu-arm (see the module docstring), or None
    where the ARM toolchain or qemu-arm is absent."""
    if missing_reason(ARM_LINUX_COMPILER, QEMU_ARM):
        return None
    program = emulation.build_driver(module, build, "arm")
    counts = []
    for steps in (10, 20):
        records = build / f"arm_{steps}.bin"
        np.ascontiguousarray(inputs[:steps], dtype="<i4").tofile(records)
        cmd = [QEMU_ARM, "-singlestep", "-d", "nochain,exec", "-D", "/dev/stderr", str(program), str(records)]
        proc = subprocess.Popen([*cmd, str(build / "arm_out.bin")], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        assert proc.stderr is not None
        counts.append(sum(line.startswith(b"Trace") for line in proc.stderr))
        if proc.wait() != 0:
            return None
    return (counts[1] - counts[0]) / 10


def operation_count(module: WrittenModule) -> tuple[int, str]:
    fn = module.definition.function
    names = {getattr(ca, n): n.removeprefix("OP_").lower() for n in dir(ca) if n.startswith("OP_")}
    skip = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}
    ops = Counter(
        names.get(fn.instruction_id(k), "?") for k in range(fn.n_instructions()) if fn.instruction_id(k) not in skip
    )
    top = ", ".join(f"{n} {c}" for n, c in ops.most_common(8))
    return sum(ops.values()), top


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", nargs="?", default="configs/digital.yaml")
    parser.add_argument("--variant", action="append")
    parser.add_argument("--real", action="append", choices=("double", "float"))
    parser.add_argument("--calls", type=int, default=1_000_000)
    args = parser.parse_args()
    wall0, cpu0, children = time.perf_counter(), time.process_time(), Children()
    study = load_study(args.study)
    names = args.variant or [c.name for c in study.controllers]
    reals = args.real or ["double", "float"]
    print(f"CPU: {cpu_model()}; {os.cpu_count()} cores; load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    print(f"study {args.study}; {args.calls} timed calls per module; the board period at 4 kHz: 250 us\n")
    compile_study(study, names)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        build = Path(tmp)
        for real in reals:
            for module in write_firmware(study, names, build / real, real, args.study):
                spec = study.controller(module.definition.variant)
                run = sil.engine_run(study, spec)
                assert run.frame is not None, run.error
                inputs = emulation.recorded_inputs(run.frame, study, module.definition)
                records = build / f"{module.definition.prefix}.bin"
                np.ascontiguousarray(inputs, dtype="<i4").tofile(records)
                program = timing_program(module, build)
                timed = {}
                for which in ("1", "0"):
                    out = subprocess.run(
                        [str(program), str(records), str(args.calls), which], capture_output=True, text=True, check=True
                    ).stdout.split()
                    timed[which] = [float(v) for v in out[:3]]
                ir = callgrind_per_step(program, records, module.definition.prefix, len(inputs))
                perf = perf_per_step(program, records, min(args.calls, 100_000))
                ops, kinds = operation_count(module)
                arm = arm_instructions_per_step(module, inputs, build / f"arm-{real}")
                rows.append((real, spec.name, timed["1"], timed["0"], ir, perf, arm, ops, kinds))
                print(
                    f"{real:6s} {spec.name:6s} step {timed['1'][0]:9.0f} ns median (10-90 %: {timed['1'][1]:.0f}-"
                    f"{timed['1'][2]:.0f}); empty loop {timed['0'][0]:.0f} ns; "
                    f"{100 * timed['1'][0] * 1e-9 / PERIOD_4KHZ_S:.1f} % of 250 us; "
                    f"callgrind {ir if ir is None else f'{ir:,.0f}'} instructions/step; "
                    f"perf {'not available here' if perf is None else f'{perf:,.0f} instructions/step'}; "
                    f"ARM (qemu) {'-' if arm is None else f'{arm:,.0f}'} instructions/step; "
                    f"{ops} operations ({kinds})",
                    flush=True,
                )
    print(
        f"\nwall {time.perf_counter() - wall0:.1f} s; CPU {time.process_time() - cpu0:.1f} s in this process and "
        f"{children.seconds():.1f} s in the processes it started; load average now "
        f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}"
    )


if __name__ == "__main__":
    main()
