"""Benchmark: size and build time of the plant's SX functions for each structure, against the paper's
plant (1 mode, no foreshortening) in the same run.  Not collected by pytest; run it directly:

    PM3RRR_CACHE_DIR=... python benchmarks/bench_plant_sizes.py
"""

from __future__ import annotations

import time

from pm3rrr.study.model.modes import MAX_MODES_PER_LINK
from pm3rrr.study.model.parameters import PlantParameters
from pm3rrr.study.model.plant import _build_plant_functions


def measure(n: int, foreshortening: bool) -> tuple[int, float]:
    start = time.perf_counter()
    functions = _build_plant_functions(PlantParameters(modes_per_link=n, foreshortening=foreshortening))
    return functions["dynamics"].n_instructions(), time.perf_counter() - start


def main() -> None:
    measure(1, False)  # warm-up: CasADi's first build in a process pays for its own start
    base_size, base_time = measure(1, False)
    print(
        f"{'modes':>5} {'foreshortening':>14} {'instructions':>12} {'x baseline':>10} {'build [s]':>9} "
        f"{'x baseline':>10}"
    )
    for n in range(1, MAX_MODES_PER_LINK + 1):
        for fs in (False, True):
            size, seconds = measure(n, fs)
            print(
                f"{n:>5} {str(fs):>14} {size:>12} {size / base_size:>10.2f} {seconds:>9.2f} "
                f"{seconds / base_time:>10.2f}"
            )
    print(f"baseline: the paper's plant, {base_size} instructions, built in {base_time:.2f} s")


if __name__ == "__main__":
    main()
