import numpy as np
import pandas as pd
import pytest

from pm3rrr.study.output.metrics import compare, compute_metrics, reduction_pct
from pm3rrr.study.run import columns as C


def _frame(name, amp):
    t = np.linspace(0.0, 0.1, 1001)
    td = 0.06
    data = {c: np.zeros_like(t) for c in C.timeseries_columns() if c not in ("variant", *C.TIME_COLUMNS)}
    move = t <= td
    data["error_x_m"] = np.where(move, amp * np.sin(np.pi * t / td), 0.0)
    data["error_y_m"] = np.where(move, amp * 0.5, 0.0)
    data["error_phi_rad"] = -2 * amp * t
    data["elastic_x_m"] = amp * np.sin(2 * np.pi * 40 * t)
    frame = pd.DataFrame({"variant": name, **C.time_key_columns(t), **data})
    return frame[C.timeseries_columns()]


def test_metrics_of_known_signals():
    amp = 1e-3
    m = compute_metrics(_frame("a", amp), 0.06, 0.1).set_index(["signal", "metric", "direction"])["value"]
    assert m[("tracking", "max_abs", "x")] == pytest.approx(amp, rel=1e-6)
    assert m[("tracking", "end_value", "x")] == pytest.approx(0.0, abs=1e-15)
    assert m[("tracking", "end_value", "phi")] == pytest.approx(2 * amp * 0.06)
    # t_M = sqrt(mean(sin^2) A^2 + (A/2)^2) = A sqrt(1/2 + 1/4)
    assert m[("tracking", "mean", "translation")] == pytest.approx(amp * np.sqrt(0.75), rel=1e-3)  # trapezoid rule
    # r_M of a ramp k t over [0, t_d]: k t_d / sqrt(3)
    assert m[("tracking", "mean", "rotation")] == pytest.approx(2 * amp * 0.06 / np.sqrt(3), rel=1e-4)
    assert m[("tracking", "residual_max", "phi")] == pytest.approx(2 * amp * 0.1)
    assert m[("elastic", "residual_max", "x")] == pytest.approx(amp, rel=1e-3)
    # the whole-run maximum sees the ramp's end at t_stop, the move's maximum only its value at t_d
    assert m[("tracking", "max_abs_run", "phi")] == pytest.approx(2 * amp * 0.1)
    assert m[("tracking", "max_abs", "phi")] == pytest.approx(2 * amp * 0.06)
    w, td = 2 * np.pi * 40, 0.06
    mean_sq = 0.5 - np.sin(2 * w * td) / (4 * w * td)  # (1/t_d) int_0^t_d sin^2(w t) dt
    assert m[("elastic", "mean", "translation")] == pytest.approx(amp * np.sqrt(mean_sq), rel=1e-3)


def test_reductions():
    assert reduction_pct(1.0, 4.0) == pytest.approx(75.0)
    assert reduction_pct(2.0, 1.0) == pytest.approx(-100.0)
    both = pd.concat([_frame("a", 1e-3), _frame("b", 4e-3)])
    comp = compare(compute_metrics(both, 0.06, 0.1), [("a", "b"), ("a", "missing")])
    assert set(comp.baseline) == {"b"}
    nonzero = comp[comp.baseline_value > 0]
    np.testing.assert_allclose(nonzero.reduction_pct, 75.0, rtol=1e-9)


def test_grid_without_t_d_is_an_error():
    frame = _frame("a", 1e-3)
    with pytest.raises(ValueError, match="t_d"):
        compute_metrics(frame, 0.06005, 0.1)


def test_time_keys_are_exact():
    t = np.arange(1001) * 1e-4  # the float grid: t_s == 0.06 matches no sample here
    keys = C.time_key_columns(t)
    assert keys["t_ns"].dtype == np.int64 and keys["sample"].dtype == np.int64
    assert keys["t_ns"][600] == 60_000_000 and keys["sample"][600] == 600
    assert list(keys["t_ns"]) == [k * 100_000 for k in range(1001)]
    assert C.unit_of("t_ns") == "ns" and C.unit_of("t_s") == "s" and C.unit_of("sample") == "1"
