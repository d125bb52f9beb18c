"""How far an FMU run is from the monolithic engine: metric and trajectory differences.

Used by the co-simulation check (``check``) and the checks with other importers (``importers``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.output.metrics import study_metrics
from pm3rrr.study.run import columns as C

#: a metric is compared relative to itself, or to this fraction of the largest metric of the same
#: variant, signal and unit when it is smaller (near-zero metrics such as y errors of an x move)
METRIC_FLOOR_FRACTION = 0.01


def metric_differences(cosim: pd.DataFrame, mono: pd.DataFrame) -> pd.DataFrame:
    """Metric-by-metric comparison (long form) of two metric tables of one variant."""
    keys = ["variant", "signal", "metric", "direction"]
    merged = mono.merge(cosim, on=keys, suffixes=("_mono", "_cosim"))
    largest = merged.groupby(["variant", "signal", "unit_mono"])["value_mono"].transform(lambda v: v.abs().max())
    scale = np.maximum(merged["value_mono"].abs(), METRIC_FLOOR_FRACTION * largest)
    merged["diff_pct"] = (merged["value_cosim"] - merged["value_mono"]).abs() / scale * 100.0
    return merged[keys + ["unit_mono", "value_mono", "value_cosim", "diff_pct"]].rename(columns={"unit_mono": "unit"})


def trajectory_differences(cosim: pd.DataFrame, mono: pd.DataFrame) -> dict[str, float]:
    """Max |cosim - mono| of pose, elastic displacement and torque on the common time grid."""
    merged = mono.merge(cosim, on="t_s", suffixes=("_mono", "_cosim"))
    out = {}
    for prefix in ("pose", "elastic"):
        for col in C.pose_columns(prefix):
            out[f"max_diff_{col}"] = float(np.max(np.abs(merged[f"{col}_mono"] - merged[f"{col}_cosim"])))
    out["max_diff_tau_nm"] = float(
        max(np.max(np.abs(merged[f"{c}_mono"] - merged[f"{c}_cosim"])) for c in C.leg_columns("tau", "nm"))
    )
    out["samples"] = len(merged)
    return out


def on_grid(mono: pd.DataFrame, times: np.ndarray, grid_s: float = 1e-7) -> pd.DataFrame:
    """The monolithic samples at ``times`` (which must be on its output grid)."""
    keys = np.round(mono["t_s"].to_numpy() / grid_s).astype(np.int64)
    wanted = np.round(np.asarray(times) / grid_s).astype(np.int64)
    sub = mono[np.isin(keys, wanted)]
    if len(sub) != len(wanted):
        raise ValueError(f"{len(wanted) - len(sub)} FMU sample times are not on the engine's output grid")
    return sub.reset_index(drop=True)


def metric_comparison(run: pd.DataFrame, mono: pd.DataFrame, study: Study) -> dict:
    """Worst metric difference [%] on the same samples, and against the engine's full output grid."""
    keys = set(np.round(mono["t_s"].to_numpy() / 1e-7).astype(np.int64))
    run = run[[k in keys for k in np.round(run["t_s"].to_numpy() / 1e-7).astype(np.int64)]].reset_index(drop=True)
    same = metric_differences(study_metrics(run, study), study_metrics(on_grid(mono, run["t_s"]), study))
    full = metric_differences(study_metrics(run, study), study_metrics(mono, study))
    worst = same.loc[same["diff_pct"].idxmax()]
    return {
        "max_metric_diff_pct": float(worst["diff_pct"]),
        "worst_metric": f"{worst['signal']} {worst['metric']} {worst['direction']}",
        "max_metric_diff_full_grid_pct": float(full["diff_pct"].max()),
        "samples": len(run),
    }
