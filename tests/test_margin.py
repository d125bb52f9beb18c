"""The margin bisection on synthetic criteria (known thresholds) and the criteria on synthetic rows."""

import math

import pytest

from pm3rrr.study.spec.sweepspec import MarginCriterion
from pm3rrr.study.sweep.margin import Bisection, criterion_passes
from pm3rrr.study.sweep.task import metric_names


def _search(bisection: Bisection, passes) -> Bisection:
    while bisection.wanted():
        for value in bisection.wanted():
            bisection.record(value, passes(value))
    return bisection


@pytest.mark.parametrize("threshold", [0.0137, 0.37, 0.99])
def test_log_bisection_brackets_a_known_threshold(threshold):
    b = _search(Bisection(1.0, 0.01, "log", 0.02, 40), lambda x: x >= threshold)
    assert b.status == "bracketed"
    assert b.bad < threshold <= b.good and b.good / b.bad - 1 <= 0.02 / 0.98
    assert len(b.probes) <= 2 + math.ceil(math.log2(math.log(100) / math.log(1.02))) + 1


def test_linear_bisection_and_a_search_upwards():
    b = _search(Bisection(0.0, 10.0, "linear", 0.001, 40), lambda x: x < 6.25)  # holds below the threshold
    assert b.status == "bracketed" and b.good < 6.25 <= b.bad and abs(b.good - b.bad) <= 0.001 * 10


def test_ends_decide_when_there_is_nothing_to_bisect():
    assert _search(Bisection(1.0, 0.01), lambda x: True).status == "holds_throughout"
    assert _search(Bisection(1.0, 0.01), lambda x: False).status == "fails_throughout"
    short = _search(Bisection(1.0, 0.01, max_probes=5), lambda x: x > 0.5)
    assert short.status == "not_converged" and len(short.probes) == 5 and short.bad < 0.5 < short.good


def _row(**values):
    row = {name: 0.0 for name in metric_names()}
    row.update(status="ok", **values)
    return row


def test_criteria_on_rows():
    tracking = MarginCriterion(kind="tracking_error", threshold_m=1e-3)
    assert criterion_passes(_row(tracking_max_abs_run_x_m=0.9e-3, tracking_max_abs_run_y_m=1e-3), tracking)
    assert not criterion_passes(_row(tracking_max_abs_run_y_m=1.1e-3), tracking)
    growth = MarginCriterion(kind="elastic_growth", growth_factor=2.0)
    assert criterion_passes(_row(elastic_max_abs_x_m=1e-4, elastic_residual_max_x_m=2e-4), growth)
    assert not criterion_passes(_row(elastic_max_abs_phi_rad=1e-4, elastic_residual_max_phi_rad=2.1e-4), growth)
    solves = MarginCriterion(kind="solver_fails")
    assert criterion_passes(_row(), solves)
    for criterion in (tracking, growth, solves):
        assert not criterion_passes({"status": "failed"}, criterion)
        assert not criterion_passes({"status": "error"}, criterion)


def test_near_continuous_compares_each_metric_with_the_continuous_run():
    near = MarginCriterion(kind="near_continuous", tolerance=0.1)
    reference = _row(**{m: 1.0 for m in near.metrics})
    assert criterion_passes(_row(**{m: 1.1 for m in near.metrics}), near, reference)
    assert criterion_passes(_row(**{m: 0.2 for m in near.metrics}), near, reference)  # better is fine
    for worse in near.metrics:  # any one metric 10 % beyond fails
        row = _row(**{m: 1.0 for m in near.metrics})
        row[worse] = 1.1 + 1e-9
        assert not criterion_passes(row, near, reference)
    assert not criterion_passes({"status": "failed"}, near, reference)
    chosen = MarginCriterion(kind="near_continuous", tolerance=0.5, metrics=["torque_hf_rms_motors_nm"])
    assert criterion_passes(
        _row(torque_hf_rms_motors_nm=1.4, tracking_mean_translation_m=9.0),
        chosen,
        reference | {"torque_hf_rms_motors_nm": 1.0},
    )


def test_a_margin_that_holds_throughout_reports_the_far_end():
    from types import SimpleNamespace

    from pm3rrr.study.sweep.margin import margins_table

    margin = SimpleNamespace(field="implementation.sample_rate_hz", criterion=MarginCriterion(kind="solver_fails"))
    plan = SimpleNamespace(spec=SimpleNamespace(margin=margin))  # what margins_table reads of a plan
    b = _search(Bisection(1e5, 1e3), lambda x: True)
    table = margins_table(plan, {"bs": b})
    assert table.iloc[0]["status"] == "holds_throughout" and table.iloc[0]["margin"] == 1e3
