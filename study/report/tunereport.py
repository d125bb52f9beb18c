"""The report of a tuning (`pm3rrr tune`): tune.md with the best gains per variant, the metrics at the
paper's and at the tuned gains with IM's reductions, the paper-versus-ours table at both, the
held-out plants' table and the fair comparison on them (``tune.validate``), the convergence figure
and, with two objectives, the Pareto front (docs/tuning.md)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from pm3rrr.study.output.files import atomic_write_bytes
from pm3rrr.study.output.metrics import reduction_pct
from pm3rrr.study.output.outdir import ResultsError
from pm3rrr.study.output.paper import paper_comparison
from pm3rrr.study.sweep.task import TORQUE_COLUMNS, metric_columns
from pm3rrr.study.sweep.tune import TRIALS_FILE, TUNE_JSON

from .figurestyle import new_figure, variant_color
from .sweeptables import metric_label
from .tables import markdown_table

#: the metrics the comparison shows besides the objectives' (runs.parquet names)
SHOWN_METRICS = (
    "elastic_max_abs_x_m",
    "elastic_mean_translation_m",
    "elastic_residual_max_x_m",
    "tracking_mean_translation_m",
    "tracking_mean_rotation_rad",
)
PAIRS = (("im", "bs"), ("im", "sp"), ("im_nc", "bs"))
#: the fair comparison's questions: which variant has the smallest held-out mean of each
CONTESTS = (
    ("tracking", "tracking_mean_translation_m"),
    ("vibration", "elastic_mean_translation_m"),
    ("torque noise", "torque_hf_rms_motors_nm"),
)
#: the held-out table's metrics (with the objectives' and the peak torques)
VALIDATION_METRICS = (
    "tracking_mean_translation_m",
    "elastic_mean_translation_m",
    "elastic_max_abs_x_m",
    "elastic_residual_max_x_m",
    "torque_hf_rms_motors_nm",
)


def read_tune(directory: Path | str) -> tuple[dict, pd.DataFrame]:
    directory = Path(directory)
    path = directory / TUNE_JSON
    if not path.is_file():
        raise ResultsError(
            f"{path}: not found. Fix: run `pm3rrr tune STUDY.yaml --out {directory}` to completion first"
        )
    return json.loads(path.read_text(encoding="utf-8")), pd.read_parquet(directory / TRIALS_FILE)


def _label(column: str) -> str:
    """A metric's label with its display unit (mm, rad; N·m for the peak torques)."""
    names = dict(metric_columns())
    if column in names:
        signal, metric, direction, _ = names[column]
        return metric_label(signal, metric, direction)
    if column in TORQUE_COLUMNS:
        return f"peak |torque| of motor {TORQUE_COLUMNS.index(column) + 1} [N·m]"
    return column


def _scale(column: str) -> float:
    """SI to the unit shown: m to mm; rad and N m as they are."""
    return 1e3 if column.endswith("_m") else 1.0


def _mean(rows: list[dict], column: str) -> float:
    values = [r[column] for r in rows if r.get("status") == "ok" and r.get(column) is not None]
    return float(np.mean(values)) if values else math.nan


def comparison_rows(data: dict) -> tuple[list[str], list[list[str]]]:
    """Per metric: each variant at the paper's and the tuned gains, and IM's reductions at both [%]."""
    variants = list(data["tune"]["gains"])
    objective_metrics = [m for o in data["tune"]["objectives"] for m in o]
    shown = list(dict.fromkeys([*objective_metrics, *SHOWN_METRICS, *TORQUE_COLUMNS]))
    columns = ["metric", *(f"{v} {which}" for v in variants for which in ("paper", "tuned"))]
    pairs = [(a, b) for a, b in PAIRS if a in variants and b in variants]
    columns += [f"{a} vs {b} {which} [%]" for a, b in pairs for which in ("paper", "tuned")]
    rows = []
    for column in shown:
        factor = _scale(column)
        value = {(v, w): _mean(data["rows"].get(f"{v}:{w}", []), column) for v in variants for w in ("paper", "tuned")}
        row = [_label(column)]
        row += [
            f"{value[(v, w)] * factor:.4g}" if not math.isnan(value[(v, w)]) else "–"
            for v in variants
            for w in ("paper", "tuned")
        ]
        for a, b in pairs:
            for w in ("paper", "tuned"):
                r = reduction_pct(value[(a, w)], value[(b, w)])
                row.append(f"{r:.1f}" if not math.isnan(r) else "–")
        rows.append(row)
    return columns, rows


def metrics_frame(data: dict, which: str) -> pd.DataFrame:
    """The long metrics table (variant, signal, metric, direction, unit, value) at ``which`` gains."""
    rows = []
    for v in data["tune"]["gains"]:
        runs = data["rows"].get(f"{v}:{which}") or data["rows"].get(f"{v}:paper", [])
        if not runs or runs[0].get("status") != "ok":
            continue
        for column, (signal, metric, direction, unit) in metric_columns():
            if column not in runs[0]:  # a board's metrics, of a tuning without a board
                continue
            rows.append(
                {
                    "variant": v,
                    "signal": signal,
                    "metric": metric,
                    "direction": direction,
                    "unit": unit,
                    "value": runs[0][column],
                }
            )
    return pd.DataFrame(rows)


def paper_rows(data: dict) -> list[list[str]]:
    """The paper-versus-ours rows at the paper's gains and at the tuned gains, side by side."""
    tables = {w: paper_comparison(metrics_frame(data, w)) for w in ("paper", "tuned")}
    rows = []
    for (_, a), (_, b) in zip(tables["paper"].iterrows(), tables["tuned"].iterrows()):
        rows.append(
            [
                a["quantity"],
                a["paper"],
                a["ours"],
                "yes" if a["agrees"] else "no",
                b["ours"],
                "yes" if b["agrees"] else "no",
            ]
        )
    return rows


def fig_convergence(trials: pd.DataFrame) -> bytes:
    """The best feasible objective so far against the trial number, per variant."""
    fig, axes = new_figure("tuning: best feasible objective so far", 1, 1, (6.5, 4.0), left_in=0.95)
    ax = axes[0][0]
    for v, group in trials[trials["state"] == "COMPLETE"].groupby("variant", sort=False):
        group = group.sort_values("trial")
        value = np.where(group["feasible"], group["raw_objective_1"], np.inf)
        best = np.minimum.accumulate(value)
        ax.step(
            group["trial"], np.where(np.isfinite(best), best, np.nan), where="post", color=variant_color(v), label=v
        )
        ax.scatter(
            group["trial"],
            np.where(group["feasible"], group["raw_objective_1"], np.nan),
            s=6,
            color=variant_color(v),
            alpha=0.4,
        )
    finite = trials["raw_objective_1"][trials["feasible"]]
    if len(finite) and (finite > 0).all():
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no feasible trial", transform=ax.transAxes, ha="center")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective 1 (SI)")
    ax.legend(fontsize="small")
    return _png(fig)


def fig_pareto(trials: pd.DataFrame) -> bytes:
    """Objective 2 against objective 1 of the feasible trials, the Pareto front of each variant joined."""
    fig, axes = new_figure("tuning: the Pareto front (feasible trials)", 1, 1, (6.5, 4.5), left_in=0.95)
    ax = axes[0][0]
    ok = trials[(trials["state"] == "COMPLETE") & trials["feasible"]]
    for v, group in ok.groupby("variant", sort=False):
        x, y = group["raw_objective_1"].to_numpy(), group["raw_objective_2"].to_numpy()
        ax.scatter(x, y, s=8, color=variant_color(v), alpha=0.4)
        order = np.argsort(x)
        front, best = [], math.inf
        for k in order:
            if y[k] < best:
                front.append(k)
                best = y[k]
        ax.plot(x[front], y[front], color=variant_color(v), marker="o", ms=3, label=v)
    ax.set_xlabel("objective 1 (SI)")
    ax.set_ylabel("objective 2 (SI)")
    ax.legend(fontsize="small")
    return _png(fig)


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def validation_lines(data: dict) -> list[str]:
    """tune.md's held-out section: per variant the plants, the unstable fraction, each metric's mean
    and percentile; then the fair comparison (the smallest held-out mean of each contest)."""
    validation = data.get("validation") or {}
    if not validation:
        return []
    spec = data["tune"].get("validate") or data["tune"].get("validate_on") or {}
    pct = next(iter(validation.values()))["percentile"]
    objective_metrics = [m for o in data["tune"]["objectives"] for m in o]
    shown = list(dict.fromkeys([*objective_metrics, *VALIDATION_METRICS, *TORQUE_COLUMNS]))
    lines = [
        "## The tuned gains on held-out plants",
        "",
        f"{spec.get('samples', '?')} plants drawn from the robust section's fields with seed {spec.get('seed', '?')} "
        "(not the tuning's)"
        + (", each with its own gauge-noise seed" if data.get("board") else "")
        + f": per variant the mean and the {pct:g}th percentile over the plants whose run solved. Unstable: the "
        "run failed, or the sampled loop linearized at rest at the final pose has an eigenvalue on or outside the "
        "unit circle.",
        "",
    ]
    variants = list(validation)
    rows = [
        ["plants", *(str(validation[v]["plants"]) for v in variants)],
        ["unstable fraction", *(f"{validation[v]['unstable_fraction']:.3f}" for v in variants)],
        ["failed runs", *(str(validation[v]["failed"]) for v in variants)],
        ["largest max |z|", *(_fmt(validation[v]["spectral_radius_max"], 6) for v in variants)],
    ]
    for column in shown:
        factor = _scale(column)
        for which, key in (("mean", "mean"), (f"p{pct:g}", "percentile")):
            cells = []
            for v in variants:
                m = validation[v]["metrics"].get(column)
                cells.append(_fmt(m[key] * factor if m else None))
            rows.append([f"{_label(column)}, {which}", *cells])
    lines += [markdown_table(["held-out plants", *variants], rows), ""]
    lines += ["## The fair comparison (held-out means)", ""]
    rows = []
    for contest, column in CONTESTS:
        means = {v: validation[v]["metrics"][column]["mean"] for v in variants if column in validation[v]["metrics"]}
        if len(means) < 2:
            continue
        order = sorted(means, key=lambda v: means[v])
        winner, second = order[0], order[1]
        against_bs = f"{reduction_pct(means[winner], means['bs']):.1f} %" if "bs" in means and winner != "bs" else "–"
        rows.append(
            [
                contest,
                f"**{winner}** ({_fmt(means[winner] * _scale(column))})",
                f"{second} ({_fmt(means[second] * _scale(column))}): "
                f"{reduction_pct(means[winner], means[second]):.1f} %",
                against_bs,
            ]
        )
    lines += [
        markdown_table(["on", "wins (mean)", "runner-up: reduction by the winner", "reduction against bs"], rows),
        "",
        "Units as in the table above (mm, N·m). A reduction is (other − winner) / other.",
        "",
    ]
    return lines


def _fmt(value, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def tune_markdown(data: dict, trials: pd.DataFrame, figures: dict[str, str]) -> str:
    spec = data["tune"]
    objective = "; ".join(
        (f"objective {k + 1}: " if len(spec["objectives"]) > 1 else "")
        + " + ".join(f"{w:g} × {m}" for m, w in o.items())
        for k, o in enumerate(spec["objectives"])
    )
    robust = spec.get("robust")
    seeds = robust.get("noise_seeds", 1) if robust else 1
    each = f" x {seeds} gauge-noise seeds" if data.get("board") and seeds > 1 else ""
    plants = (
        f"the mean over {robust['samples']} plants{each}"
        if robust and robust["statistic"] == "mean"
        else (
            f"the {robust['percentile']:g}th percentile over {robust['samples']} plants{each}"
            if robust
            else "the study's plant"
        )
    )
    lines = [
        f"# Tuning: {data['study']}",
        "",
        f"Objective: {objective} (SI), {plants}; sampler {spec['sampler']}, {spec['trials']} trials per variant, seed "
        f"{spec['seed']}.",
    ]
    board = data.get("board")
    if board:
        lines.append(
            f"On the board: every trial a run of the controller at {board['sample_rate_hz']:g} Hz with the board's "
            "delay, quantizers, gauge noise, filters, current loop and torque limit (`implementation:`)."
        )
    if spec["constraints"].get("peak_torque_nm"):
        lines.append(
            f"Constraint: every joint's peak torque at most {spec['constraints']['peak_torque_nm']:g} N·m "
            "on every plant."
        )
    for metric, bound in (spec["constraints"].get("metrics") or {}).items():
        lines.append(f"Constraint: {_label(metric)} at most {bound * _scale(metric):g} on every plant.")
    lines += ["", "## Best gains", ""]
    rows = []
    for v in spec["gains"]:
        group = trials[trials["variant"] == v]
        complete = group[group["state"] == "COMPLETE"]
        best = data["best"].get(v)
        paper = data["paper_gains"][v]
        if best is None:
            gains = "no trial met the constraints"
        else:
            gains = ", ".join(f"{g} = {x:.4g} (paper {paper[g]:g})" for g, x in best["gains"].items())
        rows.append(
            [
                v,
                gains,
                f"{int(complete['feasible'].sum())} of {len(complete)}",
                f"{group['run_cpu_s'].sum():.1f}",
                "; ".join(f"{x:.4g}" for x in data["reference_objectives"][v]),
                "; ".join(f"{x:.4g}" for x in best["objectives"]) if best else "–",
            ]
        )
    lines += [
        markdown_table(
            [
                "variant",
                "tuned gains",
                "feasible trials",
                "CPU of the trials [s]",
                "objective at paper gains",
                "at tuned gains",
            ],
            rows,
        ),
        "",
        "## Paper gains against tuned gains (the study's plant)" + (" on the board" if board else ""),
        "",
    ]
    columns, rows = comparison_rows(data)
    lines += [markdown_table(columns, rows), "", "## The paper's claims at the paper's and at the tuned gains", ""]
    lines += [
        markdown_table(
            ["quantity", "paper", "ours (paper gains)", "agrees", "ours (tuned gains)", "agrees"], paper_rows(data)
        ),
        "",
    ]
    lines += validation_lines(data)
    if figures:
        lines += ["## Figures", ""] + [f"![{n}]({p})" for n, p in figures.items()] + [""]
    return "\n".join(lines) + "\n"


def write_tune_report(directory: Path | str) -> list[Path]:
    """tune.md and figures/tune_*.png in the tuning's folder (atomic writes)."""
    directory = Path(directory)
    data, trials = read_tune(directory)
    figures = {"tune_convergence": fig_convergence(trials)}
    if len(data["tune"]["objectives"]) > 1:
        figures["tune_pareto"] = fig_pareto(trials)
    written = [atomic_write_bytes(directory / "figures" / f"{n}.png", png) for n, png in figures.items()]
    text = tune_markdown(data, trials, {n: f"figures/{n}.png" for n in figures})
    written.append(atomic_write_bytes(directory / "tune.md", text.encode()))
    return written
