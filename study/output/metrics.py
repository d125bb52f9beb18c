"""Performance metrics of paper section 8 (docs/metrics.md), from plant ground truth.

For the tracking error e = p - Xd and the elastic displacement v = p - eta, over
the move [0, t_d]:
  max_abs    max |.| per direction (paper t_r, v_i)
  end_value  |.| at t = t_d per direction (paper t_end, v_end)
  mean       t_M = sqrt(1/t_d int (e_x^2 + e_y^2) dt), r_M = sqrt(1/t_d int e_phi^2 dt) (eq. 72; v_m)
and beyond the paper:
  max_abs_run    max |.| per direction over the whole run [0, t_stop] (move and settling; not the
                 paper's maxima, which are max_abs)
  residual_max   max |.| per direction over the settling window [t_d, t_stop] (undamped links:
                 depends on t_stop, reported with it)
On a controller board (a study with ``implementation:``, docs/board.md), also:
  torque hf_rms            RMS over the run and the three motors of the applied torque's content
                           above HF_CUTOFF_HZ (a zero-phase 4th-order Butterworth high-pass on the
                           output grid; NaN when the grid's Nyquist frequency is not above it)
  torque saturated_fraction  per motor, the fraction of output samples at which the law's torque
                           exceeds the torque limit (0 without a limit)
  observer estimation_rms  RMS over the run and the legs of X^f2 - X_f2 and of X^f1 - X_f1 (the
                           estimates the law used against the truth at the same instant; NaN for bs)
Integrals use the trapezoidal rule on the output grid.
Reduction of A against B: (M_B - M_A) / M_B * 100 [%].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pm3rrr.study.run import columns as C

SIGNALS = {"tracking": "error", "elastic": "elastic"}
#: the signals of the board's metrics (:func:`board_metrics`)
BOARD_SIGNALS = ("torque", "observer")
#: the torque's "high-frequency content" is what lies above this [Hz]: about 20 times the elastic modes
#: at the home pose (38-54 Hz, `pm3rrr model info`), below the Nyquist frequency of a 1e-4 s output grid
HF_CUTOFF_HZ = 1000.0


@dataclass(frozen=True)
class MetricText:
    """How a metric is named: ``word`` inside sentences (claims, the paper comparison's quantities),
    ``name`` in tables (whose window column says the interval), ``title`` above a figure panel."""

    word: str
    name: str
    title: str


#: the metrics in the order the tables show them, with their names (the one home of metric labels)
METRIC_TEXT: dict[str, MetricText] = {
    "max_abs": MetricText("max", "max |·| over the move", "max |·| over [0, t_d]"),
    "mean": MetricText("mean", "mean (eq. 72)", "mean (eq. 72) over [0, t_d]"),
    "end_value": MetricText("end-point", "|value| at t_d", "|value| at the end point t = t_d"),
    "residual_max": MetricText("residual", "residual max |·|", "residual: max |·| over [t_d, t_stop]"),
    "max_abs_run": MetricText("whole-run max", "max |·| over the whole run", "max |·| over [0, t_stop]"),
    "hf_rms": MetricText("high-frequency RMS", f"RMS above {HF_CUTOFF_HZ:g} Hz", f"RMS above {HF_CUTOFF_HZ:g} Hz"),
    "saturated_fraction": MetricText("time in saturation", "fraction of time at the limit", "time at the limit"),
    "estimation_rms": MetricText("estimation RMS", "RMS of estimate − truth", "observer error RMS"),
}
SIGNAL_TITLES = {
    "elastic": "elastic displacement v = p − η",
    "tracking": "tracking error e = p − X_d",
    "torque": "applied joint torque τ",
    "observer": "observer estimation error X̂ − X",
}


def _end_index(t: np.ndarray, t_d: float) -> int:
    idx = int(np.argmin(np.abs(t - t_d)))
    if abs(t[idx] - t_d) > 1e-9 * max(1.0, t_d):
        raise ValueError(f"the output grid has no sample at t_d = {t_d} s; make output_step_s divide t_d")
    return idx


def variant_metrics(frame: pd.DataFrame, t_d: float, t_stop: float) -> list[dict]:
    """Metric rows (columns of :data:`~pm3rrr.study.run.columns.METRIC_COLUMNS`) of one variant's time series."""
    frame = frame.sort_values("t_s")
    t = frame["t_s"].to_numpy()
    end = _end_index(t, t_d)
    move = slice(0, end + 1)
    settle = slice(end, len(t))
    name = frame["variant"].iloc[0]
    rows = []

    def add(signal, metric, direction, value, unit, window):
        rows.append(
            {
                "variant": name,
                "signal": signal,
                "metric": metric,
                "direction": direction,
                "value": float(value),
                "unit": unit,
                "window": window,
            }
        )

    for signal, prefix in SIGNALS.items():
        cols = dict(zip(C.AXES, C.pose_columns(prefix)))
        for axis, col in cols.items():
            v = frame[col].to_numpy()
            unit = C.AXIS_UNITS[axis]
            add(signal, "max_abs", axis, np.max(np.abs(v[move])), unit, f"[0, {t_d:g}] s")
            add(signal, "max_abs_run", axis, np.max(np.abs(v)), unit, f"[0, {t_stop:g}] s")
            add(signal, "end_value", axis, abs(v[end]), unit, f"t = {t_d:g} s")
            add(signal, "residual_max", axis, np.max(np.abs(v[settle])), unit, f"[{t_d:g}, {t_stop:g}] s")
        vx, vy, vphi = (frame[cols[a]].to_numpy()[move] for a in C.AXES)
        tm = t[move]
        add(signal, "mean", "translation", np.sqrt(np.trapezoid(vx**2 + vy**2, tm) / t_d), "m", f"[0, {t_d:g}] s")
        add(signal, "mean", "rotation", np.sqrt(np.trapezoid(vphi**2, tm) / t_d), "rad", f"[0, {t_d:g}] s")
    return rows


def board_metrics(frame: pd.DataFrame, t_stop: float, torque_limit_nm: float | None) -> list[dict]:
    """The board's metric rows of one variant's time series (module docstring), over [0, t_stop]."""
    from scipy.signal import butter, sosfiltfilt

    frame = frame.sort_values("t_s")
    t = frame["t_s"].to_numpy()
    name, window = frame["variant"].iloc[0], f"[0, {t_stop:g}] s"
    rows = []

    def add(signal, metric, direction, value, unit):
        rows.append(dict(zip(C.METRIC_COLUMNS, (name, signal, metric, direction, float(value), unit, window))))

    tau = frame[C.leg_columns("tau", "nm")].to_numpy()
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    hf = float("nan")
    if step > 0 and 0.5 / step > HF_CUTOFF_HZ and len(t) > 30:
        sos = butter(4, HF_CUTOFF_HZ, btype="highpass", fs=1.0 / step, output="sos")
        hf = float(np.sqrt(np.mean(sosfiltfilt(sos, tau, axis=0) ** 2)))
    add("torque", "hf_rms", "motors", hf, "N.m")
    law = frame[C.leg_columns("tau_law", "nm")].to_numpy()
    for i, column in enumerate(law.T, start=1):
        share = 0.0 if torque_limit_nm is None else float(np.mean(np.abs(column) > torque_limit_nm))
        add("torque", "saturated_fraction", f"motor{i}", share, "1")
    for k, unit in ((2, "N^(1/2).m^(1/2)/s"), (1, "N.m2")):
        hat = frame[C.leg_columns(f"xf{k}_hat", "")].to_numpy()
        truth = frame[C.leg_columns("xf1_measured" if k == 1 else "xf2_true", "")].to_numpy()
        add("observer", "estimation_rms", f"xf{k}", np.sqrt(np.mean((hat - truth) ** 2)), unit)
    return rows


def compute_metrics(
    timeseries: pd.DataFrame, t_d: float, t_stop: float, torque_limit_nm: float | None = None
) -> pd.DataFrame:
    """Metrics of every variant in a time-series table (a board's series: with the board's metrics)."""
    rows = []
    for _, frame in timeseries.groupby("variant", sort=False):
        rows += run_metrics(frame, t_d, t_stop, torque_limit_nm)
    return pd.DataFrame(rows, columns=C.METRIC_COLUMNS)


def run_metrics(frame: pd.DataFrame, t_d: float, t_stop: float, torque_limit_nm: float | None = None) -> list[dict]:
    """Every metric row of one variant's time series: :func:`variant_metrics`, and
    :func:`board_metrics` when the series is a board's (its samples among the columns)."""
    rows = variant_metrics(frame, t_d, t_stop)
    if set(C.BOARD_COLUMNS) <= set(frame.columns):
        rows += board_metrics(frame, t_stop, torque_limit_nm)
    return rows


def metric_lookup(metrics: pd.DataFrame) -> dict[tuple[str, str, str, str], float]:
    """(variant, signal, metric, direction) -> value (SI) of a metrics table, for many look-ups."""
    keys = zip(metrics["variant"], metrics["signal"], metrics["metric"], metrics["direction"])
    return dict(zip(keys, metrics["value"].astype(float)))


def metric_value(metrics: pd.DataFrame | dict, variant: str, signal: str, metric: str, direction: str) -> float:
    """One value of a metrics table (SI), NaN where the table has none (``metrics`` may be a :func:`metric_lookup`)."""
    lookup = metrics if isinstance(metrics, dict) else metric_lookup(metrics)
    return lookup.get((variant, signal, metric, direction), float("nan"))


def reduction_pct(better: float, baseline: float) -> float:
    """(M_B - M_A) / M_B * 100; NaN when the baseline is zero."""
    return float((baseline - better) / baseline * 100.0) if baseline != 0 else float("nan")


def compare(metrics: pd.DataFrame, pairs: list[tuple[str, str]]) -> pd.DataFrame:
    """Reduction of every metric of ``better`` against ``baseline`` for each pair present."""
    keyed = metrics.set_index(["variant", "signal", "metric", "direction"])
    rows = []
    present = set(metrics["variant"])
    for better, baseline in pairs:
        if better not in present or baseline not in present:
            continue
        for (signal, metric, direction), row in keyed.loc[better].iterrows():
            base = keyed.loc[(baseline, signal, metric, direction)]
            rows.append(
                {
                    "better": better,
                    "baseline": baseline,
                    "signal": signal,
                    "metric": metric,
                    "direction": direction,
                    "better_value": row["value"],
                    "baseline_value": base["value"],
                    "unit": row["unit"],
                    "reduction_pct": reduction_pct(row["value"], base["value"]),
                }
            )
    return pd.DataFrame(rows, columns=C.COMPARISON_COLUMNS)


def study_metrics(timeseries: pd.DataFrame, study) -> pd.DataFrame:
    """:func:`compute_metrics` with the study's t_d, t_stop and torque limit."""
    return compute_metrics(timeseries, study.trajectory.duration_s, study.simulation.t_stop_s, torque_limit_of(study))


def torque_limit_of(study) -> float | None:
    """The study's board's torque limit [N m] (None: no board, or no limit)."""
    return study.implementation.actuators.torque_limit_nm if study.implementation is not None else None


def window_envelopes(frame: pd.DataFrame, t_d: float, window_s: float) -> np.ndarray:
    """The envelope of the elastic translation |p - eta| = sqrt(v_x^2 + v_y^2) [m] in successive
    windows of ``window_s`` [s] after the move: max over [t_d + k w, t_d + (k + 1) w) for every whole
    window before the end of the run (the stability criterion ``window_growth``, docs/sweeps.md)."""
    frame = frame.sort_values("t_s")
    t = frame["t_s"].to_numpy()
    vx, vy = (frame[c].to_numpy() for c in C.pose_columns("elastic")[:2])
    size = np.hypot(vx, vy)
    count = int(np.floor((t[-1] - t_d) / window_s + 1e-9))
    return np.array(
        [size[(t >= t_d + k * window_s - 1e-12) & (t < t_d + (k + 1) * window_s - 1e-12)].max() for k in range(count)]
    )
