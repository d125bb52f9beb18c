"""A small, plausible results directory (sines and decays) in the schema of `pm3rrr run`.

Used by the figure and report tests until (and beside) real runs: it writes
timeseries, metrics, comparisons, paper_comparison and manifest exactly as the
brief of issue 4 describes them, for the variants bs, sp, im and im_nc.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from pm3rrr.study.run.columns import (
    AXES,
    COMPARISON_COLUMNS,
    GROUPS,
    METRIC_COLUMNS,
    time_key_columns,
    timeseries_columns,
)

T_D = 0.06
T_STOP = 0.10
VARIANTS = ("bs", "sp", "im", "im_nc")
LABELS = {
    "bs": "backstepping (rigid model)",
    "sp": "singular perturbation (p = 0)",
    "im": "integral manifold (p = 2)",
    "im_nc": "integral manifold without the stiffness-cancelling term (ours)",
}
#: vibration amplitude [m] and tracking amplitude [m] per variant (bs worst, im best)
AMPLITUDE = {"bs": (1.6e-3, 2.0e-3), "sp": (1.1e-3, 1.2e-3), "im": (0.9e-3, 0.2e-3), "im_nc": (1.0e-3, 0.4e-3)}
START = np.array([0.1875, 0.1875 / np.sqrt(3.0), 0.0])
A0 = 0.030


def _blend(tau):
    tau = np.clip(tau, 0.0, 1.0)
    return 126 * tau**5 - 420 * tau**6 + 540 * tau**7 - 315 * tau**8 + 70 * tau**9


def _variant_frame(variant: str, t: np.ndarray) -> dict[str, np.ndarray]:
    a_v, a_e = AMPLITUDE[variant]
    phase = {"bs": 0.0, "sp": 0.3, "im": 0.6, "im_nc": 0.9}[variant]
    bump = np.sin(np.pi * np.clip(t / T_D, 0, 1))  # 0 at both ends of the move
    decay = np.where(t <= T_D, 1.0, np.exp(-(t - T_D) / (0.01 if variant != "bs" else 0.1)))
    osc = np.sin(2 * np.pi * 40 * t + phase)
    cols: dict[str, np.ndarray] = {}
    ref = START[None, :] + np.outer(_blend(t / T_D), [A0, 0.0, 0.0])
    elastic = np.stack(
        [
            a_v * osc * (0.3 + bump) * decay,
            0.5 * a_v * np.cos(2 * np.pi * 40 * t + phase) * (0.3 + bump) * decay,
            0.9 * a_v * osc * bump * decay,
        ],
        axis=1,
    )
    ramp = 0.15 * a_e * np.clip(t / T_D, 0, 1) * decay  # a non-zero end-point error
    error = np.stack(
        [
            a_e * bump + 0.2 * a_e * osc * decay + ramp,
            0.6 * a_e * bump * np.sin(np.pi * t / T_D) - ramp,
            0.8 * a_e * bump**2 + 0.5 * ramp,
        ],
        axis=1,
    )
    pose = ref + error
    rigid = pose - elastic
    for name, arr in (("ref", ref), ("pose", pose), ("rigid", rigid), ("elastic", elastic), ("error", error)):
        for k, a in enumerate(AXES):
            cols[f"{name}_{a}_{'rad' if a == 'phi' else 'm'}"] = arr[:, k]
    for i in (1, 2, 3):
        shift = 2 * np.pi * i / 3
        cols[f"theta{i}_rad"] = 1.7 + 0.1 * _blend(t / T_D) + shift
        cols[f"theta_dot{i}_rad_s"] = 3.0 * bump * np.cos(shift)
        curvature = 0.4 * a_v / 1e-3 * osc * decay * np.cos(shift + phase) + 0.2 * bump
        cols[f"curvature{i}_per_m"] = curvature
        cols[f"curvature_rate{i}_per_m_s"] = np.gradient(curvature, t)
        manifold = 0.2 * bump * np.cos(shift)
        cols[f"manifold_curvature{i}_per_m"] = np.full_like(t, np.nan) if variant == "bs" else manifold
        tau0 = 2.0 * np.sin(2 * np.pi * t / T_D + shift) * (t <= T_D)
        tau2 = np.zeros_like(t) if variant in ("bs", "sp") else 0.05 * np.cos(2 * np.pi * t / T_D + shift)
        tauf = np.zeros_like(t) if variant == "bs" else 0.3 * osc * decay * np.sin(shift + 1.0)
        cols[f"tau0_{i}_nm"] = tau0
        cols[f"eps2_tau2_{i}_nm"] = tau2
        cols[f"tauf_{i}_nm"] = tauf
        cols[f"tau{i}_nm"] = tau0 + tau2 + tauf  # tau2 holds the applied eps^2 tau2
        xf1 = (curvature - manifold) / 0.233
        xf2 = 0.483 * np.gradient(xf1, t)
        lag = 1.0 - np.exp(-t / 0.002)
        cols[f"xf1_measured{i}"] = xf1
        cols[f"xf2_true{i}"] = xf2
        cols[f"xf1_hat{i}"] = np.full_like(t, np.nan) if variant == "bs" else xf1 * lag
        cols[f"xf2_hat{i}"] = np.full_like(t, np.nan) if variant == "bs" else xf2 * lag
    cols["energy_j"] = 0.5 * bump**2
    cols["power_w"] = np.gradient(cols["energy_j"], t)
    return cols


def _metrics(ts: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for variant, frame in ts.groupby("variant", sort=False):
        t = frame["t_s"].to_numpy()
        move = t <= T_D + 1e-12
        settle = t >= T_D - 1e-12
        i_end = int(np.argmin(np.abs(t - T_D)))
        for signal, prefix in (("tracking", "error"), ("elastic", "elastic")):
            vals = {a: frame[f"{prefix}_{a}_{'rad' if a == 'phi' else 'm'}"].to_numpy() for a in AXES}
            for a in AXES:
                unit = "rad" if a == "phi" else "m"
                rows.append((variant, signal, "max_abs", a, float(np.max(np.abs(vals[a][move]))), unit, "[0, t_d]"))
                rows.append((variant, signal, "max_abs_run", a, float(np.max(np.abs(vals[a]))), unit, "[0, t_stop]"))
                rows.append((variant, signal, "end_value", a, float(vals[a][i_end]), unit, "t = t_d"))
                rows.append(
                    (variant, signal, "residual_max", a, float(np.max(np.abs(vals[a][settle]))), unit, "[t_d, t_stop]")
                )
            trans = np.sqrt(np.trapezoid(vals["x"][move] ** 2 + vals["y"][move] ** 2, t[move]) / T_D)
            rot = np.sqrt(np.trapezoid(vals["phi"][move] ** 2, t[move]) / T_D)
            rows.append((variant, signal, "mean", "translation", float(trans), "m", "[0, t_d]"))
            rows.append((variant, signal, "mean", "rotation", float(rot), "rad", "[0, t_d]"))
    return pd.DataFrame(rows, columns=METRIC_COLUMNS)


def _comparisons(metrics: pd.DataFrame, pairs) -> pd.DataFrame:
    rows = []
    key = ["signal", "metric", "direction"]
    for better, baseline in pairs:
        a = metrics[metrics.variant == better].set_index(key)
        b = metrics[metrics.variant == baseline].set_index(key)
        for idx in a.index:
            va, vb = abs(a.loc[idx, "value"]), abs(b.loc[idx, "value"])
            rows.append((better, baseline, *idx, va, vb, a.loc[idx, "unit"], (vb - va) / vb * 100.0))
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)


def _paper_comparison(metrics: pd.DataFrame) -> pd.DataFrame:
    def value(v, s, m, d):
        sel = metrics[(metrics.variant == v) & (metrics.signal == s) & (metrics.metric == m) & (metrics.direction == d)]
        return float(sel["value"].iloc[0])

    rows = []
    for v, paper in (("bs", 1.579), ("sp", 1.112), ("im", 0.970)):
        ours = value(v, "elastic", "mean", "translation") * 1e3
        rows.append(
            (
                f"mean elastic displacement, translation, {v.upper()} (mm)",
                paper,
                ours,
                abs(ours - paper) / paper < 0.5,
                "absolute values depend on assumed parameters",
            )
        )
    for v, paper in (("bs", 1.4e-3), ("sp", 9.863e-4), ("im", 6.872e-4)):
        ours = value(v, "elastic", "mean", "rotation")
        rows.append(
            (
                f"mean elastic displacement, rotation, {v.upper()} (rad)",
                paper,
                ours,
                abs(ours - paper) / paper < 0.5,
                "",
            )
        )
    red = (
        (value("bs", "tracking", "max_abs", "x") - value("im", "tracking", "max_abs", "x"))
        / value("bs", "tracking", "max_abs", "x")
        * 100
    )
    rows.append(("max tracking error x, IM vs BS (% lower)", 91.41, red, red > 0, "direction of the change"))
    rows.append(("end-point error, SP vs BS", float("nan"), float("nan"), False, "SP better than BS here"))
    return pd.DataFrame(rows, columns=["quantity", "paper", "ours", "agrees", "note"])


def manifest(study: str = "synthetic", failed: tuple[str, ...] = ()) -> dict:
    variants = {}
    for k, v in enumerate(VARIANTS):
        ok = v not in failed
        variants[v] = {
            "status": "ok" if ok else "failed",
            "error": None if ok else "step size below 1e-14 s",
            "failed_at_s": None if ok else 0.031,
            "kind": v if v != "im_nc" else "im",
            "build_time_s": 1.0 + k,
            "label": LABELS[v],
            "reproduction": v != "im_nc",
            "solver": {
                "method": "Radau",
                "steps": 812 + 10 * k,
                "nfev": 4021 + k,
                "njev": 33 + k,
                "nlu": 290 + k,
                "wall_time_s": 1.25 + 0.5 * k,
                "success": ok,
                "message": "The solver successfully reached the end of the integration interval."
                if ok
                else "Required step size is less than spacing",
            },
        }
    return {
        "study": study,
        "study_file": "configs/paper.yaml",
        "study_hash": "3f1c0de2a9b84e55" * 4,
        "created_utc": "2026-12-14T02:30:00Z",
        "package_versions": {"pm3rrr": "0.1.0", "numpy": "2.1.0", "scipy": "1.14.1", "casadi": "3.6.7"},
        "study_definition": {
            "name": study,
            "description": "synthetic results for tests",
            "trajectory": {"kind": "poly9", "start": START.tolist(), "displacement": [A0, 0.0, 0.0], "duration_s": T_D},
            "simulation": {"t_stop_s": T_STOP, "output_step_s": 5e-4, "method": "Radau", "rtol": 1e-6},
            "controllers": [{"name": v, "label": LABELS[v]} for v in VARIANTS],
        },
        "model_info": {
            "derived": {
                "link_stiffness_nm3": 4.291666666666668,
                "tip_shape_phi_l_m2": 0.013333333333333336,
                "hub_inertia_kg_m2": 0.11364,
                "epsilon": 0.48271079202547773,
                "epsilon_squared": 0.233009708737864,
            },
            "sources": {"base_side_m": "paper", "platform_radius_m": "assumed"},
            "home_pose": {"x_m": 0.1875, "y_m": 0.10825317547305484, "phi_rad": 0.0},
            "frequencies_motors_locked_hz": [38.45032865066374, 38.450328650663764, 51.575694570093184],
            "frequencies_motors_free_hz": [41.2681902017307, 41.26819020173072, 53.78314348698959],
        },
        "t_d_s": T_D,
        "t_stop_s": T_STOP,
        "variants": variants,
    }


def write_synthetic_results(
    directory: Path, study: str = "synthetic", n_samples: int = 201, failed: tuple[str, ...] = ()
) -> Path:
    """Write a complete results dir at ``directory`` (created) and return it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0.0, T_STOP, n_samples)
    frames = []
    for v in VARIANTS:
        if v in failed:
            continue
        cols = _variant_frame(v, t)
        frame = pd.DataFrame({"variant": v, **time_key_columns(t), **cols})
        frames.append(frame[timeseries_columns()])
    ts = pd.concat(frames, ignore_index=True)
    assert set(ts.columns) == set(timeseries_columns()) and all(c in ts for g in GROUPS.values() for c in g)
    metrics = _metrics(ts)
    pairs = [
        (a, b)
        for a, b in (("im", "bs"), ("im", "sp"), ("sp", "bs"), ("im_nc", "bs"))
        if a not in failed and b not in failed
    ]
    ts.to_parquet(directory / "timeseries.parquet", index=False)
    metrics.to_parquet(directory / "metrics.parquet", index=False)
    _comparisons(metrics, pairs).to_parquet(directory / "comparisons.parquet", index=False)
    _paper_comparison(metrics).to_parquet(directory / "paper_comparison.parquet", index=False)
    (directory / "manifest.json").write_text(json.dumps(manifest(study, failed), indent=2))
    return directory


_WRITTEN: dict[str, Path] = {}


def reported_results(tmp_path_factory) -> Path:
    """One synthetic results dir with figures and report written, shared by the figure and report tests
    (drawing and saving every figure takes seconds; do it once per session)."""
    if "dir" not in _WRITTEN:
        from pm3rrr.study.report.report import write_report

        directory = write_synthetic_results(tmp_path_factory.mktemp("results") / "synthetic")
        write_report(directory)
        _WRITTEN["dir"] = directory
    return _WRITTEN["dir"]
