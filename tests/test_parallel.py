"""Variants side by side in processes give the very same runs as one after the other."""

import multiprocessing
import time

import numpy as np
import pytest
from fmu_support import short_study

from pm3rrr.study.run.batch import run_study

pytestmark = [pytest.mark.slow]


def test_parallel_runs_equal_sequential_ones_in_the_study_order():
    study = short_study()  # to the end of the move
    names = ["sp", "bs", "im"]
    events = []
    sequential = run_study(study, names)
    parallel = run_study(study, names, progress=lambda n, e: events.append((n, e)), workers=2)
    assert [r.name for r in parallel] == names
    for a, b in zip(sequential, parallel):
        assert a.status == b.status == "ok"
        assert a.stats.steps == b.stats.steps and a.stats.nfev == b.stats.nfev
        np.testing.assert_array_equal(
            a.timeseries.select_dtypes("number").to_numpy(), b.timeseries.select_dtypes("number").to_numpy()
        )
    for name in names:  # each variant starts once and ends once, in that order
        mine = [e for n, e in events if n == name]
        assert mine == ["start", "ok"]


def test_an_interruption_keeps_the_finished_run_and_leaves_no_workers():
    study = short_study()
    kept = []

    def on_done(run):
        kept.append(run)
        raise KeyboardInterrupt  # Ctrl-C right after the first run finished

    before = set(multiprocessing.active_children())  # another test's processes may still be ending
    with pytest.raises(KeyboardInterrupt):
        run_study(study, ["bs", "im"], on_done=on_done, workers=2)
    assert [r.status for r in kept] == ["ok"]
    # a worker a pool's manager thread forks in its last moments (CPython replaces dead workers
    # even under fork) ends by itself within moments; a left-behind worker would not
    deadline = time.monotonic() + 5.0
    while set(multiprocessing.active_children()) - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert set(multiprocessing.active_children()) - before == set()


def test_an_empty_cache_builds_each_set_of_parts_once(tmp_path, monkeypatch):
    from pm3rrr.study.control.parts import missing_parts
    from pm3rrr.study.control.variants import ControllerStructure

    study = short_study()
    structures = [ControllerStructure.of(c) for c in study.controllers]
    monkeypatch.setenv("PM3RRR_CACHE_DIR", str(tmp_path))
    groups = missing_parts(structures)
    assert len(groups) == 2 and {s.kind == "im" for s in groups} == {True, False}  # im and im_nc share
