"""A sweep on a real dask cluster whose workers start with empty function caches (issue 20, part 3).

`dask scheduler` and two `dask worker --nthreads 1` processes on 127.0.0.1, each worker with its own
PM3RRR_CACHE_DIR, as on other machines, and without gcc on its PATH: a worker can run compiled only
with the loops the client compiled and shipped.  Every row must say so and equal the row of the same
point run in this process, exactly: the workers run the very library bytes compiled here, and the
compiled integrator (c/ivp.c) does its own LU, no BLAS, so no thread count changes a rounding."""

import copy
import logging
import shutil
import sys
import threading
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.sweep import compiled as shipping
from pm3rrr.study.sweep.loopback import loopback_cluster
from pm3rrr.study.sweep.plan import load_sweep
from pm3rrr.study.sweep.store import current_table, read_manifest
from pm3rrr.study.sweep.task import COUNT_COLUMNS, TORQUE_COLUMNS, metric_names, run_task
from pm3rrr.study.systems import compiler, native

pytestmark = [pytest.mark.slow]
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc (on PATH) to compile the loops")

SHORT = {
    "name": "cluster",
    "trajectory": {"kind": "poly9", "duration_s": 0.06},
    "simulation": {"t_stop_s": 0.06, "output_step_s": 0.001},
    "limits": {"max_wall_time_s": 60},
    "sweep": {"grid": {"plant.platform_mass_kg": [0.4, 0.5, 0.6]}, "variants": ["bs", "sp"]},
}
COMPARED = [*metric_names(board=False), *TORQUE_COLUMNS, *COUNT_COLUMNS, "status", "evaluation", "compiled"]


def _study_file(tmp_path) -> Path:
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(copy.deepcopy(SHORT), sort_keys=False))
    return path


@pytest.mark.dask
@pytest.mark.gcc
@needs_gcc
def test_fresh_gccless_workers_run_the_shipped_loops_and_equal_local_rows(tmp_path, monkeypatch):
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path / "client-cache"))  # leaves the session's cache as it was
    study_file = _study_file(tmp_path)
    out = tmp_path / "out"
    no_gcc = {"PATH": str(Path(sys.executable).parent)}  # the venv's commands only
    with loopback_cluster(tmp_path / "cluster", workers=2, worker_env=no_gcc) as cluster:
        result = CliRunner().invoke(app, ["sweep", str(study_file), "--out", str(out), "--scheduler", cluster.address])
        assert result.exit_code == 0, result.output + cluster.output()
        caches = cluster.caches
    output = " ".join(result.output.split())
    assert "evaluated: 6 radau5/compiled" in output and "interpreted" not in output, output
    manifest = read_manifest(out)
    shipped = manifest["cluster"]["shipped"]
    assert sorted(name.split("-")[0] for name in shipped) == ["ivp", "loop_bs", "loop_sp"]
    assert manifest["evaluations"] == {"radau5/compiled": 6}
    assert {entry["evaluation"] for entry in manifest["planned"]} == {"radau5/compiled"}
    # the integrator shipped is the one this process loaded (from whichever cache it was first built in)
    client_solver = Path(native.solver_library()._name)
    for cache in caches:  # each worker's cache holds the shipped entries, byte for byte the client's
        for name in shipped:
            for lib in (cache / name).glob("*.so"):
                own = client_solver if name.startswith("ivp-") else compiler.cache_root() / name / lib.name
                assert lib.read_bytes() == own.read_bytes(), lib
    table = current_table(out)
    assert len(table) == 6 and set(table["evaluation"]) == {"radau5/compiled"} and table["compiled"].all()
    plan = load_sweep(study_file)
    for run in plan.runs():
        local = run_task(run.point.study, run.variant, run.key)
        row = table[(table.point == run.point.index) & (table.variant == run.variant)].iloc[0]
        assert row["worker"] != local["worker"]  # it ran on the cluster
        for column in COMPARED:
            assert row[column] == local[column], (run.point.index, run.variant, column)


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """This process with an empty function cache of its own (as a new worker machine has)."""
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _bs_point(tmp_path):
    run = load_sweep(_study_file(tmp_path)).runs()[0]
    assert run.variant == "bs"
    return run


@pytest.mark.gcc
@needs_gcc
def test_concurrent_tasks_of_a_worker_compile_a_missing_loop_once(tmp_path, fresh_cache, monkeypatch):
    run = _bs_point(tmp_path)
    calls = []  # gcc runs: one library per compiled loop (bs has no memory: its dynamics)
    real = compiler.build_library
    monkeypatch.setattr(compiler, "build_library", lambda fn, *a, **k: calls.append(fn.name()) or real(fn, *a, **k))
    rows: list[dict] = []
    tasks = [
        threading.Thread(target=lambda: rows.append(run_task(run.point.study, "bs", run.key, compile_missing=True)))
        for _ in range(3)
    ]
    for task in tasks:
        task.start()
    for task in tasks:
        task.join()
    assert len(calls) == 1, calls  # one compile; the other tasks waited for it and loaded it
    assert [r["evaluation"] for r in rows] == ["radau5/compiled"] * 3
    assert [e.name.split("-")[0] for e in fresh_cache.iterdir() if e.name.startswith("loop_")] == ["loop_bs"]


def test_a_worker_without_gcc_runs_interpreted_and_says_why(tmp_path, fresh_cache, monkeypatch, caplog):
    run = _bs_point(tmp_path)
    monkeypatch.setenv("PATH", str(tmp_path / "no-tools"))
    with caplog.at_level(logging.WARNING, logger="pm3rrr.sweep"):
        row = run_task(run.point.study, "bs", run.key, compile_missing=True)
    assert (row["status"], row["evaluation"], row["compiled"]) == ("ok", "Radau/interpreted", False)
    assert "loop_bs runs interpreted (no C compiler (gcc) on PATH)" in caplog.text and "Fix: install gcc" in caplog.text


@pytest.mark.gcc
@needs_gcc
def test_a_shipped_entry_that_does_not_match_its_manifest_is_refused(tmp_path, fresh_cache):
    """A library changed on the way (or an entry of another cache) is not written into the worker's cache."""
    from pm3rrr.study.control.closedloop import closed_loop_system
    from pm3rrr.study.run.batch import compile_study

    run = _bs_point(tmp_path)
    client_cache = tmp_path / "client"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PM3RRR_CACHE_DIR", str(client_cache))
        compile_study(run.point.study, ["bs"])
        entries = shipping.loop_entries(run.point.study, ["bs"])
        name = compiler.entry_dir(closed_loop_system(run.point.study, run.point.study.controller("bs")).system).name
    loop = next(e for e in entries if e.name == name)
    library = loop.files["dynamics.so"]
    tampered = {**loop.files, "dynamics.so": library[:-1] + bytes([library[-1] ^ 0xFF])}
    other = shipping.EntryFiles(name.replace("loop_bs", "loop_sp"), loop.files)  # bs's library under sp's name
    done = shipping.install([shipping.EntryFiles(name, tampered), other])
    assert done[name] == "refused: dynamics.so does not match the checksum in its manifest"
    assert done[other.name].startswith("refused: dynamics.so: its manifest was written for the entry")
    assert not (fresh_cache / name).exists() and not (fresh_cache / other.name).exists()
    assert shipping.install([loop]) == {name: "installed"}
    assert shipping.install([loop]) == {name: "present"}
    row = run_task(run.point.study, "bs", run.key)  # no compile asked: the shipped library serves
    assert row["evaluation"] == "radau5/compiled"
