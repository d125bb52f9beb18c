"""Benchmark (not a test): the CPU and wall time of the design commands, every process counted.

    .venv/bin/python benchmarks/bench_design.py [--tune configs/tuned.yaml] [--margin configs/margin_epsilon.yaml]

Runs, each in a fresh process into a fresh folder, and prints the machine, the load average before and
after each, the wall time and the CPU-s of the command and every process it started (``os.wait4``: a
local dask cluster's workers included):

* `pm3rrr analyze configs/paper.yaml` (the linear analysis of the paper's four variants);
* with ``--margin``: `pm3rrr sweep` of that margin study;
* with ``--tune``: `pm3rrr tune` of that study (the trials, then the paper and tuned gains).

The function cache is the environment's (``PM3RRR_CACHE_DIR``): run `pm3rrr compile` of each study first
for the compiled loops, or count their compile in. On a loaded machine the CPU-s are the steadier number.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PM3RRR = [str(Path(sys.executable).parent / "pm3rrr")]  # the console script beside this Python


def _measure(label: str, args: list[str]) -> None:
    load = os.getloadavg()
    start = time.perf_counter()
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    code = os.waitstatus_to_exitcode(status)
    cpu = usage.ru_utime + usage.ru_stime
    after = os.getloadavg()
    print(
        f"{label}: {wall:.1f} s wall, {cpu:.1f} CPU-s (all processes), exit {code}; "
        f"load average {load[0]:.2f} before, {after[0]:.2f} after",
        flush=True,
    )
    if code:
        print((proc.stderr.read() if proc.stderr else b"").decode()[-2000:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tune", help="a study with a tune section, e.g. configs/tuned.yaml")
    parser.add_argument("--margin", help="a study with a margin sweep, e.g. configs/margin_epsilon.yaml")
    opts = parser.parse_args()
    print(f"{platform.node()}: {os.cpu_count()} CPUs, Python {platform.python_version()}")
    with tempfile.TemporaryDirectory(prefix="pm3rrr-bench-design-") as tmp:
        _measure("analyze configs/paper.yaml", [*PM3RRR, "analyze", "configs/paper.yaml", "--out", f"{tmp}/analysis"])
        if opts.margin:
            _measure(f"sweep {opts.margin}", [*PM3RRR, "sweep", opts.margin, "--out", f"{tmp}/margin"])
        if opts.tune:
            _measure(f"tune {opts.tune}", [*PM3RRR, "tune", opts.tune, "--out", f"{tmp}/tune"])


if __name__ == "__main__":
    main()
