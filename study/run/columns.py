"""Names and units of every column the study writes (the results' schema, in one place).

``timeseries.parquet`` holds one row per output sample and variant, with the
columns of :func:`timeseries_columns`; ``metrics.parquet`` and
``comparisons.parquet`` have the columns of :data:`METRIC_COLUMNS` and
:data:`COMPARISON_COLUMNS`.  Units are in the names (SI: m, rad, N m, s, 1/m) and
repeated in the parquet schema metadata.
"""
from __future__ import annotations

AXES = ("x", "y", "phi")
AXIS_UNITS = {"x": "m", "y": "m", "phi": "rad"}
LEGS = (1, 2, 3)


def pose_columns(prefix: str) -> list[str]:
    """e.g. ``pose_columns('error')`` -> ['error_x_m', 'error_y_m', 'error_phi_rad']."""
    return [f"{prefix}_{a}_{AXIS_UNITS[a]}" for a in AXES]


def leg_columns(prefix: str, unit: str) -> list[str]:
    """e.g. ``leg_columns('tau', 'nm')`` -> ['tau1_nm', 'tau2_nm', 'tau3_nm']; no unit: ['xf1_hat1', ...]."""
    return [f"{prefix}{i}_{unit}" if unit else f"{prefix}{i}" for i in LEGS]


#: signal groups of the time series: group -> columns (also the MCAP channels)
GROUPS: dict[str, list[str]] = {
    "reference": pose_columns("ref"),
    "platform_pose": pose_columns("pose"),
    "rigid_pose": pose_columns("rigid"),
    "elastic_displacement": pose_columns("elastic"),
    "tracking_error": pose_columns("error"),
    "motor_angles": leg_columns("theta", "rad") + leg_columns("theta_dot", "rad_s"),
    "curvatures": leg_columns("curvature", "per_m") + leg_columns("curvature_rate", "per_m_s")
    + leg_columns("manifold_curvature", "per_m"),
    # tau = tau0 + tau2 + tauf, where the tau2_ columns hold the applied eps^2 tau2
    "torques": leg_columns("tau", "nm") + leg_columns("tau0_", "nm") + leg_columns("tau2_", "nm")
    + leg_columns("tauf_", "nm"),
    "observer": leg_columns("xf1_hat", "") + leg_columns("xf2_hat", "") + leg_columns("xf1_true", "")
    + leg_columns("xf2_true", ""),
    "energy": ["energy_j", "power_w"],
}


#: leg columns (prefix, unit) -> the system output port they come from ("part.port"); the
#: fast-part ports are NaN for controllers without a fast part (bs)
LEG_SOURCES: dict[tuple[str, str], str] = {
    ("theta", "rad"): "plant.theta", ("theta_dot", "rad_s"): "plant.theta_dot",
    ("curvature", "per_m"): "plant.m", ("curvature_rate", "per_m_s"): "plant.m_dot",
    ("manifold_curvature", "per_m"): "controller.manifold_curvature",
    ("tau", "nm"): "controller.tau", ("tau0_", "nm"): "controller.tau0", ("tau2_", "nm"): "controller.tau2",
    ("tauf_", "nm"): "controller.tauf",
    ("xf1_hat", ""): "controller.xf1", ("xf2_hat", ""): "controller.xf2",
    ("xf1_true", ""): "controller.xf1_measured", ("xf2_true", ""): "controller.xf2_true",
}
FAST_PART_COLUMNS = (("manifold_curvature", "per_m"), ("xf1_hat", ""), ("xf2_hat", ""))


#: exact time keys beside the floating-point ``t_s``: ``sample`` (0, 1, 2, ... on the output grid) and
#: ``t_ns`` (int64 nanoseconds), so ``WHERE t_ns = 60000000`` or ``sample = 600`` finds t = 0.06 s
TIME_COLUMNS = ["sample", "t_ns", "t_s"]


def time_key_columns(times_s) -> dict:
    """The time columns of one run on its output grid ``times_s`` [s]: sample index, t [ns] (int64), t [s]."""
    import numpy as np

    times_s = np.asarray(times_s, dtype=float)
    return {"sample": np.arange(len(times_s), dtype=np.int64),
            "t_ns": np.rint(times_s * 1e9).astype(np.int64), "t_s": times_s}


def timeseries_columns() -> list[str]:
    cols = ["variant", *TIME_COLUMNS]
    for names in GROUPS.values():
        cols += names
    return cols


def unit_of(column: str) -> str:
    """Unit of a time-series column, read off its suffix."""
    for suffix, unit in (("_per_m_s", "1/(m s)"), ("_per_m", "1/m"), ("_rad_s", "rad/s"), ("_rad", "rad"),
                         ("_m", "m"), ("_nm", "N m"), ("_ns", "ns"), ("_s", "s"), ("_j", "J"), ("_w", "W")):
        if column.endswith(suffix):
            return unit
    return "1"  # also the sample index  # fast variables X_f1, X_f2 are scaled curvatures (paper eq. 2, 11)


# Columns of metrics.parquet (long form, one value per row):
#   variant, signal (tracking | elastic), metric, direction, value, unit, window
#   metric: max_abs      max |.| over the move [0, t_d] (the paper's maxima; the paper comparison uses these)
#           max_abs_run  max |.| over the whole run [0, t_stop] (includes the settling; NOT the paper's maxima)
#           end_value    |.| at t = t_d
#           mean         t_M / r_M (eq. 72) over [0, t_d]
#           residual_max max |.| over the settling window [t_d, t_stop]
#   window: the interval in words, e.g. "[0, 0.06] s", "t = 0.06 s"
#   direction: x | y | phi for every metric but mean; translation | rotation for mean
METRIC_COLUMNS = ["variant", "signal", "metric", "direction", "value", "unit", "window"]
COMPARISON_COLUMNS = ["better", "baseline", "signal", "metric", "direction", "better_value", "baseline_value",
                      "unit", "reduction_pct"]
