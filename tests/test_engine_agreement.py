"""How far compiled and interpreted runs of the paper's four loops agree (the figures docs/systems.md states).

* The compiled ``dynamics`` is CasADi's expanded SX function written as C: at any state it equals
  that SX function evaluated by CasADi's virtual machine to the last bit.  The interpreted loop is
  the MX graph, whose sums and products associate differently: it agrees to rounding (1e-12).
* Whole runs: radau5 on the compiled loop against scipy's Radau on the interpreted loop (the engine's
  reference): the same algorithm, so nearly the same steps, and every metric within 1e-5 relative.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pm3rrr.study.definitions.study import load_study
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run import batch, engine

pytestmark = [
    pytest.mark.slow,
    pytest.mark.gcc,
    pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the system C compiler (gcc)"),
]

METRIC_RTOL = 1e-5


@pytest.fixture(scope="module")
def paper():
    study = load_study("configs/paper.yaml")
    batch.compile_study(study)
    return study


@pytest.mark.parametrize("variant", ["bs", "sp", "im", "im_nc"])
def test_the_compiled_loop_equals_its_sx_function_to_the_last_bit(paper, variant):
    spec = paper.controller(variant)
    compiled, _ = engine.prepare_variant(paper, spec, compiled=True)
    interpreted, _ = engine.prepare_variant(paper, spec, compiled=False)
    assert compiled.compiled and not interpreted.compiled
    system = compiled.system
    sx = system.functions["dynamics"].expand()
    rng = np.random.default_rng(7)
    x0 = compiled.initial_state()
    for t in (0.0, 0.021, 0.05):
        x = x0 + 0.05 * rng.standard_normal(system.n_states) * system.typical_sizes
        args = (t, x, np.zeros(system.n_inputs), compiled.params, np.zeros(0))
        got = [np.asarray(v) for v in compiled._dynamics(*args)]
        for a, b in zip(got, sx(*args)):
            np.testing.assert_array_equal(a, np.asarray(b))
        for a, b in zip(got, interpreted._dynamics(*args)):
            b = np.asarray(b)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())


@pytest.mark.parametrize("variant", ["bs", "sp", "im", "im_nc"])
def test_radau5_runs_agree_with_the_interpreted_reference_runs(paper, variant):
    spec = paper.controller(variant)
    fast = engine.run_variant(paper, spec)
    reference = engine.run_variant(paper, spec, compiled=False)
    assert fast.evaluation == "radau5/compiled" and reference.evaluation == "Radau/interpreted"
    assert abs(fast.stats.steps - reference.stats.steps) <= 0.05 * reference.stats.steps
    a = study_metrics(fast.timeseries, paper)["value"].to_numpy()
    b = study_metrics(reference.timeseries, paper)["value"].to_numpy()
    np.testing.assert_allclose(a, b, rtol=METRIC_RTOL, atol=1e-12)


def test_without_the_compiled_integrator_a_compiled_loop_runs_with_scipys_radau(paper, monkeypatch):
    from pm3rrr.study.systems import native

    monkeypatch.setattr(native, "_UNAVAILABLE", "no C compiler (test)")
    run = engine.run_variant(paper, paper.controller("bs"))
    assert run.status == "ok" and run.evaluation == "Radau/compiled" and run.stats.method == "Radau"
    with pytest.raises(ValueError, match="compiled integrator"):
        engine.run_variant(paper, paper.controller("bs"), sample_period_s=1e-4)
