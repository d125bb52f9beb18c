"""Benchmark of `pm3rrr sweep` through dask: CPU per run, every process counted, cluster vs local.

Not collected by pytest. Run: ``.venv/bin/python benchmarks/bench_sweep.py [RUNS] [--baseline REF]``
(default 100 runs).  With ``--baseline REF`` the same benchmark then runs on the code of git revision REF
(``git archive`` into a temporary folder, imported in its place), so both sets of figures come from one
run on this machine.

RUNS im runs of the paper's study (im's K_f varied, so every run is distinct) go through
:func:`run_sweep` four ways, each into a folder of its own:

* ``cluster, shipped``: a loopback cluster (``dask scheduler`` and two ``dask worker --nthreads 1``
  processes, each worker with an empty function cache of its own, as on other machines); the client
  compiles im once and ships it (what ``pm3rrr sweep --scheduler`` does);
* ``cluster, worker-compiled``: the same with nothing shipped, each worker compiling im at first use;
* ``local``: a LocalCluster of two workers sharing the client's (compiled) cache;
* ``cluster, interpreted``: the baseline, a loopback cluster with fresh caches and compile_loops=False
  (what every sweep through --scheduler did before: every worker builds and runs interpreted).

And ``local, Monte Carlo``: ``configs/montecarlo_mismatch.yaml`` cut to RUNS / 4 plants (4 variants each)
on a LocalCluster of two workers, once, cluster start included (what ``pm3rrr sweep`` costs a user).

Each sweep runs twice on the same cluster: the first sweep pays the builds (the workers' symbolic
build, the compile), the second runs RUNS other points on the warm workers: its CPU per run is the
steady state.  CPU is user + system of this process (client, and a LocalCluster's in-process
scheduler), of every process of the cluster (scheduler, nannies, workers) and of the compilers
they ran; with wall time and the load average before and after.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack, nullcontext
from pathlib import Path

import psutil
import yaml

from pm3rrr.study.run.batch import compile_study
from pm3rrr.study.sweep.loopback import loopback_cluster
from pm3rrr.study.sweep.plan import load_sweep
from pm3rrr.study.sweep.runner import dask_client, run_sweep


def _plan(folder: Path, runs: int, offset: float):
    data = yaml.safe_load(open("configs/paper.yaml"))
    data["name"] = "bench_sweep"
    grid = {"linspace": [50.0 + offset, 70.0 + offset, runs]}
    data["sweep"] = {"grid": {"controllers[im].gains.k_f": grid}, "variants": ["im"]}
    path = folder / f"bench_sweep_{offset:g}.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_sweep(path)


def _cpu(proc: psutil.Process) -> float:
    """User + system CPU [s] of ``proc`` and of the children it reaped (its compilers)."""
    t = proc.cpu_times()
    return t.user + t.system + t.children_user + t.children_system


def _cpu_split() -> tuple[float, float]:
    """(this process: the client, and a LocalCluster's scheduler; every live descendant: a cluster's
    scheduler, nannies and workers, loopback or local)."""
    me = psutil.Process()
    rest = 0.0
    for child in me.children(recursive=True):
        try:
            rest += _cpu(child)
        except psutil.NoSuchProcess:
            pass
    return _cpu(me), rest


def _sweeps(name: str, plans, folder: Path, connect: Callable, compile_loops: bool) -> list[dict]:
    """Both sweeps of ``plans`` on one cluster; per sweep: runs, evaluations, CPU, wall."""
    results = []
    with connect() as cluster, ExitStack() as stack:  # a LoopbackCluster, or None: a LocalCluster
        if cluster is None:
            scheduler = stack.enter_context(dask_client(workers=2))[1].address
        else:
            scheduler = cluster.address
        for k, plan in enumerate(plans):
            client0, workers0 = _cpu_split()
            wall0 = time.perf_counter()
            outcome = run_sweep(plan, folder / f"{name}-{k}", scheduler=scheduler, compile_loops=compile_loops)
            wall = time.perf_counter() - wall0
            client1, workers1 = _cpu_split()
            assert outcome.ok == len(plan.runs()), outcome
            client, rest = client1 - client0, workers1 - workers0
            results.append(
                {
                    "name": name,
                    "sweep": k,
                    "runs": outcome.ran,
                    "cpu": client + rest,
                    "client": client,
                    "wall": wall,
                    **outcome.evaluations(),
                }
            )
    return results


def _print(r: dict) -> None:
    how = ", ".join(f"{n} {k}" for k, n in r.items() if "/" in k)
    phase = "first (builds)" if r["sweep"] == 0 else "second (warm) "
    print(
        f"  {r['name']:<25} {phase} {r['runs']:4d} runs {r['cpu']:7.1f} CPU-s {r['cpu'] / r['runs']:6.3f} CPU-s/run"
        f" (client {r['client'] / r['runs']:.3f}) {r['wall']:6.1f} s wall [{how}]",
        flush=True,
    )


def _montecarlo(folder: Path, runs: int) -> None:
    """The local Monte Carlo of montecarlo_mismatch.yaml cut to runs / 4 plants: CPU per run, all processes."""
    data = yaml.safe_load(open("configs/montecarlo_mismatch.yaml"))
    data["sweep"]["random"]["samples"] = max(1, runs // 4)
    path = folder / "montecarlo_cut.yaml"
    path.write_text(yaml.safe_dump(data))
    plan = load_sweep(path)
    compile_study(plan.base, plan.variants)
    client0, workers0 = _cpu_split()
    wall0 = time.perf_counter()
    with dask_client(workers=2) as (_, info):
        outcome = run_sweep(plan, folder / "montecarlo", scheduler=info.address)
        client1, workers1 = _cpu_split()
    wall = time.perf_counter() - wall0
    cpu = client1 - client0 + workers1 - workers0
    print(
        f"  {'local, Monte Carlo':<25} {len(plan.points)} plants x 4 {outcome.ran:4d} runs {cpu:7.1f} CPU-s "
        f"{cpu / max(1, outcome.ran):6.3f} CPU-s/run (cluster start included) {wall:6.1f} s wall",
        flush=True,
    )


def _baseline(ref: str, runs: int) -> None:
    """This benchmark again on the code of git revision ``ref`` (its own caches)."""
    import shutil
    import subprocess

    root = Path(__file__).resolve().parents[1]
    tmp = Path(tempfile.mkdtemp(prefix="pm3rrr-bench-sweep-base-"))
    (tmp / "src").mkdir()
    archive = subprocess.run(["git", "archive", ref], cwd=root, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp / "src")], input=archive, check=True)
    (tmp / "pkg" / "pm3rrr").mkdir(parents=True)
    for top in ("study", "cli", "fmu"):
        (tmp / "pkg" / "pm3rrr" / top).symlink_to(tmp / "src" / top)
    print(f"\nbaseline: the same on {ref} (its code, its caches)", flush=True)
    env = {**os.environ, "PYTHONPATH": str(tmp / "pkg")}
    subprocess.run([sys.executable, __file__, str(runs)], cwd=root, env=env, check=False)
    shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--baseline")]
    runs = int(args[0]) if args else 100
    with tempfile.TemporaryDirectory(prefix="pm3rrr-bench-sweep-") as tmp:
        folder = Path(tmp)
        os.environ["PM3RRR_CACHE_DIR"] = str(folder / "client-cache")  # a cold client cache: the build is measured
        plans = [_plan(folder, runs, 0.0), _plan(folder, runs, 0.5)]
        print(f"bench_sweep: 2 x {runs} im runs of the paper's study (k_f varied); {os.cpu_count()} cores")
        print(f"load before: {os.getloadavg()}", flush=True)
        cpu0, wall0 = _cpu(psutil.Process()), time.perf_counter()
        compile_study(plans[0].base, ["im"])
        print(
            f"  client compile of im (symbolic build + gcc): {_cpu(psutil.Process()) - cpu0:.1f} CPU-s, "
            f"{time.perf_counter() - wall0:.1f} s wall",
            flush=True,
        )
        cases = [
            ("cluster, shipped", lambda: loopback_cluster(folder / "c1"), True),
            ("cluster, worker-compiled", lambda: _worker_compiled(folder / "c2"), True),
            ("local", lambda: nullcontext(None), True),
            ("cluster, interpreted", lambda: loopback_cluster(folder / "c3"), False),
        ]
        results = []
        for name, connect, compile_loops in cases:
            for r in _sweeps(name, plans, folder, connect, compile_loops):
                _print(r)
                results.append(r)
        try:
            _montecarlo(folder, runs)
        except Exception as exc:  # the baseline's code may not run it
            print(f"  local, Monte Carlo: not run ({type(exc).__name__}: {exc})")
        print(f"load after: {os.getloadavg()}")
        warm = {r["name"]: r["cpu"] / r["runs"] for r in results if r["sweep"] == 1}
        base = warm["cluster, interpreted"]
        print(
            f"steady state, CPU per run (all processes): interpreted baseline {base:.3f}; "
            + ", ".join(f"{name} {cpu:.3f} ({base / cpu:.1f}x less)" for name, cpu in warm.items() if cpu != base)
        )


class _worker_compiled:
    """A loopback cluster whose client ships nothing: each worker compiles im at its first task."""

    def __init__(self, folder: Path):
        self.inner = loopback_cluster(folder)

    def __enter__(self):
        from pm3rrr.study.sweep import runner

        self.ship, runner.ship = runner.ship, lambda client, entries: None
        return self.inner.__enter__()

    def __exit__(self, *exc):
        from pm3rrr.study.sweep import runner

        runner.ship = self.ship
        return self.inner.__exit__(*exc)


if __name__ == "__main__":
    main()
    _ref = next((a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--baseline=")), None)
    if _ref:
        _baseline(_ref, int(next((a for a in sys.argv[1:] if not a.startswith("--")), "100")))
