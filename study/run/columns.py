"""Names and units of every column the study writes (the results' schema, in one place), and the
one map from the closed loop's output ports to the time-series columns.

``timeseries.parquet`` holds one row per output sample and variant, with the columns of
:func:`timeseries_columns`, made by :func:`timeseries_frame` from the loop's ports (the engine's
runs and the FMU co-simulations alike); ``metrics.parquet`` and ``comparisons.parquet`` have the
columns of :data:`METRIC_COLUMNS` and :data:`COMPARISON_COLUMNS`.  Units are in the names (SI: m,
rad, N m, s, 1/m) and repeated in the parquet schema metadata.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from pm3rrr.study.systems.units import unit_of_name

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
    "curvatures": leg_columns("curvature", "per_m")
    + leg_columns("curvature_rate", "per_m_s")
    + leg_columns("manifold_curvature", "per_m"),
    # tau = tau0 + eps^2 tau2 + tauf
    "torques": leg_columns("tau", "nm")
    + leg_columns("tau0_", "nm")
    + leg_columns("eps2_tau2_", "nm")
    + leg_columns("tauf_", "nm"),
    "observer": leg_columns("xf1_hat", "")
    + leg_columns("xf2_hat", "")
    + leg_columns("xf1_measured", "")
    + leg_columns("xf2_true", ""),
    "energy": ["energy_j", "power_w"],
}


#: the samples and commands of a controller on a board (``implementation:``), beside the true signals
BOARD_GROUP = "board"
BOARD_LEG_SOURCES: dict[tuple[str, str], str] = {
    ("theta_measured", "rad"): "controller.theta_measured",
    ("theta_dot_measured", "rad_s"): "controller.theta_dot_measured",
    ("curvature_measured", "per_m"): "controller.m_measured",
    ("tau_law", "nm"): "controller.tau_law",  # the law's torque at the last instant, before the limit
    ("tau_command", "nm"): "controller.command",  # what the board drives: limited, delayed
}
BOARD_COLUMNS = [c for (prefix, unit) in BOARD_LEG_SOURCES for c in leg_columns(prefix, unit)]


def groups_of(columns) -> dict[str, list[str]]:
    """The signal groups a time series has: :data:`GROUPS`, and the board's when its columns are there."""
    return {**GROUPS, BOARD_GROUP: BOARD_COLUMNS} if set(BOARD_COLUMNS) <= set(columns) else dict(GROUPS)


# --- the one map from the closed loop's output ports to the columns -----------------------------------
#: pose columns (prefix) -> the loop's output port ("part.port") they come from
POSE_SOURCES: dict[str, str] = {
    "ref": "controller.reference",
    "pose": "plant.pose",
    "rigid": "plant.rigid_pose",
    "elastic": "plant.elastic",
    "error": "tracking.error",
}
#: leg columns (prefix, unit) -> the loop's output port they come from
LEG_SOURCES: dict[tuple[str, str], str] = {
    ("theta", "rad"): "plant.theta",
    ("theta_dot", "rad_s"): "plant.theta_dot",
    ("curvature", "per_m"): "plant.m",
    ("curvature_rate", "per_m_s"): "plant.m_dot",
    ("manifold_curvature", "per_m"): "controller.manifold_curvature",
    ("tau", "nm"): "actuator.tau",
    ("tau0_", "nm"): "controller.tau0",
    ("eps2_tau2_", "nm"): "controller.eps2_tau2",
    ("tauf_", "nm"): "controller.tauf",
    ("xf1_hat", ""): "controller.xf1_hat",
    ("xf2_hat", ""): "controller.xf2_hat",
    ("xf1_measured", ""): "controller.xf1_measured",
    ("xf2_true", ""): "controller.xf2_true",
}
ENERGY_SOURCE = "plant.energy"  # kinetic and strain energy [J]
#: columns of the fast part: NaN for controllers without fast control (bs), which have no observer
FAST_PART_COLUMNS = (("manifold_curvature", "per_m"), ("xf1_hat", ""), ("xf2_hat", ""))


def source_ports() -> list[str]:
    """Every output port the time series reads (what a co-simulation must give)."""
    return list(dict.fromkeys([*POSE_SOURCES.values(), *LEG_SOURCES.values(), ENERGY_SOURCE]))


def timeseries_frame(variant: str, times_s, ports: Mapping[str, np.ndarray], fast_control: bool = True) -> pd.DataFrame:
    """The time-series table of one run from the loop's output ports (``"part.port"`` -> (n, size)
    array on the output grid ``times_s``): the engine's and the co-simulations' one map.  A loop on a
    board (its samples among the ports) gets the board's columns too."""
    missing = [p for p in source_ports() if p not in ports]
    if missing:
        raise KeyError(f"the time series needs the output ports {missing}")
    n = len(times_s)
    data = time_key_columns(times_s)
    for prefix, port in POSE_SOURCES.items():
        data.update(dict(zip(pose_columns(prefix), np.asarray(ports[port]).T)))
    for (prefix, unit), port in LEG_SOURCES.items():
        arr = np.full((n, 3), np.nan) if not fast_control and (prefix, unit) in FAST_PART_COLUMNS else ports[port]
        data.update(dict(zip(leg_columns(prefix, unit), np.asarray(arr).T)))
    board = all(port in ports for port in BOARD_LEG_SOURCES.values())
    if board:
        for (prefix, unit), port in BOARD_LEG_SOURCES.items():
            data.update(dict(zip(leg_columns(prefix, unit), np.asarray(ports[port]).T)))
    data["energy_j"] = np.asarray(ports[ENERGY_SOURCE]).sum(axis=1)
    torque, rate = ports[LEG_SOURCES[("tau", "nm")]], ports[LEG_SOURCES[("theta_dot", "rad_s")]]
    data["power_w"] = np.einsum("ij,ij->i", torque, rate)  # tau . theta_dot
    frame = pd.DataFrame(data)
    frame.insert(0, "variant", variant)
    return frame[timeseries_columns(board)]


#: exact time keys beside the floating-point ``t_s``: ``sample`` (0, 1, 2, ... on the output grid) and
#: ``t_ns`` (int64 nanoseconds), so ``WHERE t_ns = 60000000`` or ``sample = 600`` finds t = 0.06 s
TIME_COLUMNS = ["sample", "t_ns", "t_s"]


def time_key_columns(times_s) -> dict:
    """The time columns of one run on its output grid ``times_s`` [s]: sample index, t [ns] (int64), t [s]."""
    times_s = np.asarray(times_s, dtype=float)
    return {
        "sample": np.arange(len(times_s), dtype=np.int64),
        "t_ns": np.rint(times_s * 1e9).astype(np.int64),
        "t_s": times_s,
    }


def timeseries_columns(board: bool = False) -> list[str]:
    """The time series' columns in order; ``board``: with the board's (a study with ``implementation:``)."""
    cols = ["variant", *TIME_COLUMNS]
    for names in GROUPS.values():
        cols += names
    return cols + (BOARD_COLUMNS if board else [])


def unit_of(column: str) -> str:
    """Unit of a time-series column, read off its suffix (:mod:`~pm3rrr.study.systems.units`); the sample
    index and the fast variables X_f1, X_f2 (scaled curvatures, paper eq. 2, 11) are written '1'."""
    return unit_of_name(column)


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
COMPARISON_COLUMNS = [
    "better",
    "baseline",
    "signal",
    "metric",
    "direction",
    "better_value",
    "baseline_value",
    "unit",
    "reduction_pct",
]
