"""Benchmark of `pm3rrr sweep`: runs per minute with 1 and 2 workers, per-run overhead, 1,000-run projection.

Not collected by pytest. Run: ``.venv/bin/python benchmarks/bench_sweep.py [RUNS]`` (default 8).

The same sweep (RUNS points of the paper's study, im only, im's K_f varied so that every run is
distinct) runs three ways:

* baseline: in this process, one run after the other (:func:`run_task`, no dask, no writing);
* on a LocalCluster of 1 worker and of 2 workers (one thread each), each worker warmed first (its
  closed loop built), so the figures are the steady state a long sweep sees.

Printed: runs/minute of each, the scaling 2 workers / 1 worker, the per-run overhead of
scheduling and writing (wall x workers - time inside the runs, per run), and the projected wall
time of 1,000 im runs on 2 workers (steady-state rate plus the cluster start and build measured
here). The machine's load is printed beside, since the two cores may be shared.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

from pm3rrr.study.sweep.plan import load_sweep
from pm3rrr.study.sweep.runner import dask_client, run_sweep
from pm3rrr.study.sweep.task import run_task


def _study_file(folder: Path, runs: int) -> Path:
    data = yaml.safe_load(open("configs/paper.yaml"))
    data["name"] = "bench_sweep"
    data["sweep"] = {"grid": {"controllers[im].gains.k_f": {"linspace": [50.0, 70.0, runs]}}, "variants": ["im"]}
    path = folder / "bench_sweep.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _warm(study) -> float:
    """Build im's closed loop in this worker (what the first run of a sweep pays)."""
    from pm3rrr.study.run.engine import prepare_variant

    start = time.perf_counter()
    prepare_variant(study, study.controller("im"))
    return time.perf_counter() - start


def _on_cluster(plan, workers: int, folder: Path) -> dict:
    started = time.perf_counter()
    with dask_client(workers=workers) as (client, info):
        up = time.perf_counter() - started
        builds = client.run(_warm, plan.base)
        warm = time.perf_counter() - started - up
        t0 = time.perf_counter()
        rows: list[dict] = []
        outcome = run_sweep(plan, folder / f"w{workers}", scheduler=info.address, on_result=rows.append)
        wall = time.perf_counter() - t0
    inside = sum(r["run_time_s"] for r in rows)
    assert outcome.ok == len(plan.runs()), outcome
    return {
        "workers": workers,
        "wall_s": wall,
        "runs": len(rows),
        "per_min": 60 * len(rows) / wall,
        "overhead_s": (wall * workers - inside) / len(rows),
        "start_s": up,
        "build_s": max(builds.values()),
        "warm_s": warm,
        "run_s": inside / len(rows),
    }


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    os.environ.setdefault("PM3RRR_CACHE_DIR", str(Path(tempfile.gettempdir()) / "pm3rrr-bench-cache"))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        plan = load_sweep(_study_file(folder, runs))
        print(f"bench_sweep: {runs} im runs of the paper's study (k_f varied); load before: {os.getloadavg()}")
        first = plan.runs()[0]
        run_task(first.point.study, "im", first.key)  # build in this process (not timed)
        t0 = time.perf_counter()
        for r in plan.runs():
            run_task(r.point.study, "im", r.key)
        serial = time.perf_counter() - t0
        base = 60 * runs / serial
        print(f"baseline  in-process, serial: {serial:7.2f} s  {base:6.1f} runs/min  ({serial / runs:.2f} s per run)")
        results = [_on_cluster(plan, w, folder) for w in (1, 2)]
        for r in results:
            print(
                f"cluster {r['workers']} worker(s):          {r['wall_s']:7.2f} s  {r['per_min']:6.1f} runs/min  "
                f"(run {r['run_s']:.2f} s, overhead {r['overhead_s']:.3f} s per run; "
                f"cluster start {r['start_s']:.1f} s,"
                f" worker build {r['build_s']:.1f} s)"
            )
        one, two = results
        print(
            f"scaling 2 workers / 1 worker: {two['per_min'] / one['per_min']:.2f}x (ideal 2.00x on 2 free cores); "
            f"1 worker / baseline: {one['per_min'] / base:.2f}x"
        )
        projected = 1000 * 60 / two["per_min"] + two["start_s"] + two["build_s"]
        print(
            f"projected wall time of 1,000 im runs on 2 workers: {projected / 60:.1f} min "
            f"({1000 / two['per_min']:.1f} min of runs + {two['start_s'] + two['build_s']:.0f} s start and build)"
        )
        print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
