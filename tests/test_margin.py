"""The margin bisection on synthetic criteria (known thresholds) and the criteria on synthetic rows."""

import math

import pytest

from pm3rrr.study.definitions.sweepspec import MarginCriterion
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
    growth = MarginCriterion(kind="residual_to_move_peak", growth_factor=2.0)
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


def test_stability_criteria_on_rows():
    from pm3rrr.study.sweep.margin import has_columns
    from pm3rrr.study.sweep.task import LINEAR_COLUMN, WINDOW_COLUMNS

    linear = MarginCriterion(kind="linear_poles")
    assert criterion_passes(_row(**{LINEAR_COLUMN: -0.5}), linear)
    assert not criterion_passes(_row(**{LINEAR_COLUMN: 0.0}), linear)  # on the imaginary axis: not stable
    window = MarginCriterion(kind="window_growth", window_s=0.1)
    first, last = WINDOW_COLUMNS[:2]
    assert criterion_passes(_row(**{first: 1e-4, last: 0.9e-4}), window)
    assert not criterion_passes(_row(**{first: 1e-4, last: 1.1e-4}), window)
    assert criterion_passes(_row(**{first: 1e-12, last: 5e-10}), window)  # both at the noise floor: at rest
    assert not has_columns(_row(), window) and has_columns(_row(**{first: 1.0, last: 1.0}), window)
    assert has_columns({"status": "failed"}, linear)  # a failed run fails whatever the criterion reads


def test_window_envelopes_see_growth_and_decay():
    import numpy as np
    import pandas as pd

    from pm3rrr.study.output.metrics import window_envelopes

    t = np.linspace(0.0, 0.46, 4601)
    for rate, grows in ((-5.0, False), (3.0, True)):
        v = 1e-4 * np.exp(rate * t) * np.sin(2 * np.pi * 20 * t)
        frame = pd.DataFrame({"t_s": t, "elastic_x_m": v, "elastic_y_m": 0.5 * v, "elastic_phi_rad": 0 * v})
        env = window_envelopes(frame, 0.06, 0.1)
        assert env.size == 4 and (env[-1] > env[0]) == grows
        expected = np.hypot(1.0, 0.5) * 1e-4 * np.exp(rate * (0.06 if rate < 0 else 0.16))
        assert env[0] == pytest.approx(expected, rel=0.08)  # the crest nearest the window edge


@pytest.mark.parametrize(
    "criterion, words",
    [
        ({"kind": "elastic_growth", "growth_factor": 2.0}, "renamed 'residual_to_move_peak'"),
        ({"kind": "window_growth"}, "needs a window"),
    ],
)
def test_criterion_errors_name_the_fix(criterion, words):
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match=words):
        MarginCriterion.model_validate(criterion)


def test_window_growth_needs_the_horizon():
    from pm3rrr.study.definitions.study import StudyError, parse_study

    data = {
        "name": "m",
        "simulation": {"t_stop_s": 0.2},
        "sweep": {
            "margin": {
                "field": "plant.stiffness_scale",
                "passes_at": 1.0,
                "fails_at": 0.1,
                "criterion": {"kind": "window_growth", "window_s": 0.1},
            }
        },
    }
    with pytest.raises(StudyError, match=r"sweep\.margin\.criterion\.window_s: 3 windows of 0\.1 s"):
        parse_study(data, check_path=False)


def test_margin_probes_have_no_wall_time_limit():
    from pm3rrr.study.definitions.study import Study
    from pm3rrr.study.sweep.margin import without_wall_limit

    limits = without_wall_limit(Study(name="s")).limits.solver_limits()
    assert limits.max_wall_time_s == math.inf and limits.stopped(10**9, 1e9) is not None  # steps still count
    assert limits.stopped(1, 1e12) is None
