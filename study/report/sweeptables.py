"""A sweep folder read (:class:`SweepResults`) and its tables: the overview, a grid's metrics against
its fields, a random sweep's percentiles, where each of the paper's claims holds (and, over a random
sweep's plants, the fraction where it holds and the worst plants), the margins and the failures.

Metric values stay SI in the files; tables show mm and rad (:data:`.tables.DISPLAY_SCALE`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pm3rrr.study.output.metrics import reduction_pct  # noqa: E402
from pm3rrr.study.output.paper import PAPER_REDUCTIONS  # noqa: E402
from pm3rrr.study.sweep.store import MARGINS_FILE, current_table, read_manifest  # noqa: E402
from pm3rrr.study.sweep.task import metric_column, metric_columns  # noqa: E402

from .tables import (
    DISPLAY_SCALE,  # noqa: E402
    Table,
    fmt,
)

REPORT_MD = "report.md"
REPORT_HTML = "report.html"
FIGURES_DIR = "figures"
#: the metrics the sweep tables lead with: (signal, metric, direction)
#: the metrics whose distributions a random sweep draws as ECDFs: t_M and v_m of eq. 72
ECDF_METRICS = (("tracking", "mean", "translation"), ("elastic", "mean", "translation"))
HEADLINE = (
    ("elastic", "max_abs", "x"),
    ("elastic", "mean", "translation"),
    ("tracking", "max_abs", "x"),
    ("tracking", "mean", "translation"),
    ("tracking", "mean", "rotation"),
)
PAIRS = (("im", "bs"), ("im", "sp"))
PERCENTILES = (5, 25, 50, 75, 95)
MAX_FAILURE_ROWS = 50


def _unit(signal: str, metric: str, direction: str) -> str:
    return next(u for _, (s, m, d, u) in metric_columns() if (s, m, d) == (signal, metric, direction))


def column_of(signal: str, metric: str, direction: str) -> str:
    return metric_column(signal, metric, direction, _unit(signal, metric, direction))


def display(signal: str, metric: str, direction: str) -> tuple[float, str]:
    """(scale, unit) to show a metric in (mm for lengths, rad for angles)."""
    return DISPLAY_SCALE.get(_unit(signal, metric, direction), (1.0, _unit(signal, metric, direction)))


def metric_label(signal: str, metric: str, direction: str) -> str:
    return f"{signal} {metric} {direction} [{display(signal, metric, direction)[1]}]"


class SweepResults:
    """A sweep folder read: manifest, current runs (one row per point x variant), margins."""

    def __init__(self, directory: Path | str):
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        self.table = current_table(self.directory, self.manifest)
        path = self.directory / MARGINS_FILE
        self.margins = pd.read_parquet(path) if path.is_file() else None

    @property
    def kind(self) -> str:
        return self.manifest.get("sweep_kind", "grid")

    @property
    def fields(self) -> list[str]:
        return list(self.manifest["fields"])

    @property
    def variants(self) -> list[str]:
        present = set(self.table["variant"]) if not self.table.empty else set()
        return [v for v in self.manifest["variants"] if v in present]

    def ok(self) -> pd.DataFrame:
        return self.table[self.table["status"] == "ok"]

    def wide(self, signal: str, metric: str, direction: str) -> pd.DataFrame:
        """Point x variant values of one metric (SI), with the fields as columns; NaN where a run failed."""
        col = column_of(signal, metric, direction)
        frame = self.table.pivot_table(index="point", columns="variant", values=col, aggfunc="first", dropna=False)
        fields = self.table.drop_duplicates("point").set_index("point")[self.fields]
        return fields.join(frame).sort_index()


def present_pairs(res: SweepResults) -> list[tuple[str, str]]:
    """IM against BS and SP where the sweep ran them; else its last variant against its first."""
    pairs = [p for p in PAIRS if p[0] in res.variants and p[1] in res.variants]
    return pairs or ([(res.variants[-1], res.variants[0])] if len(res.variants) > 1 else [])


def reductions(wide: pd.DataFrame, better: str, baseline: str) -> pd.Series:
    """Reduction of ``better`` against ``baseline`` [%] at each point (NaN where either is missing)."""
    if better not in wide or baseline not in wide:
        return pd.Series(math.nan, index=wide.index)
    return pd.Series(
        [
            reduction_pct(a, b) if not (math.isnan(a) or math.isnan(b)) else math.nan
            for a, b in zip(wide[better], wide[baseline])
        ],
        index=wide.index,
    )


# --- tables ------------------------------------------------------------------------------------


def overview_table(res: SweepResults) -> Table:
    m = res.manifest
    counts = res.table["status"].value_counts().to_dict() if not res.table.empty else {}
    cluster = m.get("cluster") or {}
    rows = [
        ["study", m["study"]],
        ["kind", res.kind],
        ["fields", ", ".join(res.fields)],
        ["variants", ", ".join(m["variants"])],
        ["points", fmt(m.get("points"))],
        ["runs planned", str(len(m["planned"]))],
        ["runs stored", ", ".join(f"{k} {v}" for k, v in counts.items()) or "none"],
        ["interrupted", "yes" if m.get("interrupted") else "no"],
        [
            "earlier plans in this folder",
            str(len(m.get("previous_plans") or [])) + " (their runs stay in runs.parquet)",
        ],
        [
            "cluster (last run)",
            f"{cluster.get('kind', '–')} {cluster.get('workers', '')} workers"
            if cluster
            else "none (every run reused)",
        ],
        [
            "versions",
            ", ".join(
                f"{k} {v}"
                for k, v in m.get("package_versions", {}).items()
                if k in ("pm3rrr", "casadi", "scipy", "dask", "distributed")
            ),
        ],
    ]
    return Table("overview", "Sweep", ["", ""], rows)


def grid_table(res: SweepResults, signal: str, metric: str, direction: str) -> Table:
    """One metric against the point's field values: a column per variant, then IM's reductions."""
    wide = res.wide(signal, metric, direction)
    scale, unit = display(signal, metric, direction)
    variants = [v for v in res.variants if v in wide]
    pairs = present_pairs(res)
    rows = []
    for point, row in wide.iterrows():
        rows.append(
            [fmt(row[f]) for f in res.fields]
            + [fmt(row[v] * scale) for v in variants]
            + [fmt(reductions(wide.loc[[point]], *p).iloc[0]) for p in pairs]
        )
    columns = [*res.fields, *(f"{v} [{unit}]" for v in variants), *(f"{a} vs {b} [%]" for a, b in pairs)]
    return Table(
        f"grid-{signal}-{metric}-{direction}",
        f"{signal} {metric} {direction} [{unit}] per point",
        columns,
        rows,
        "reduction [%] = (baseline − better) / baseline × 100; – where a run failed",
    )


def percentile_table(res: SweepResults) -> Table:
    rows = []
    for signal, metric, direction in HEADLINE:
        col = column_of(signal, metric, direction)
        scale, unit = display(signal, metric, direction)
        for v in res.variants:
            values = res.ok()[res.ok()["variant"] == v][col].dropna().to_numpy() * scale
            if len(values):
                rows.append(
                    [
                        f"{signal} {metric} {direction} [{unit}]",
                        v,
                        str(len(values)),
                        *(fmt(np.percentile(values, q)) for q in PERCENTILES),
                    ]
                )
    return Table(
        "percentiles",
        "Distribution over the samples (ok runs)",
        ["metric", "variant", "n", *(f"p{q}" for q in PERCENTILES)],
        rows,
    )


def reduction_percentile_table(res: SweepResults) -> Table:
    rows = []
    for signal, metric, direction in HEADLINE:
        wide = res.wide(signal, metric, direction)
        for better, baseline in PAIRS:
            red = reductions(wide, better, baseline).dropna()
            if len(red):
                rows.append(
                    [
                        f"{signal} {metric} {direction}",
                        f"{better} vs {baseline}",
                        str(len(red)),
                        *(fmt(np.percentile(red, q)) for q in PERCENTILES),
                        f"{(red > 0).mean() * 100:.0f}",
                    ]
                )
    return Table(
        "reduction-percentiles",
        "IM's reductions over the samples [%]",
        ["metric", "pair", "n", *(f"p{q}" for q in PERCENTILES), "samples with a reduction [%]"],
        rows,
    )


def _where(res: SweepResults, wide: pd.DataFrame, points) -> str:
    """The field values of ``points`` in a few words (one field: its values; a random sweep: the field
    whose values differ most between those points and the others; a grid: each point's)."""
    rows = wide.loc[list(points), res.fields]
    if res.kind == "random":
        others = wide.drop(index=list(points))[res.fields]
        spread = wide[res.fields].std().replace(0.0, math.nan)
        shift = ((rows.median() - others.median()) / spread).abs().dropna()
        if len(others) and len(shift):
            f = shift.idxmax()
            return (
                f"{len(rows)} samples; {f} differs most there: median {fmt(rows[f].median())} "
                f"against {fmt(others[f].median())} where it holds"
            )
    if len(res.fields) == 1:
        values = [fmt(v) for v in rows[res.fields[0]]]
        return (
            f"{res.fields[0]} = "
            + ", ".join(values[:12])
            + (f" and {len(values) - 12} more" if len(values) > 12 else "")
        )
    shown = "; ".join(", ".join(f"{f} = {fmt(r[f])}" for f in res.fields) for _, r in rows.head(6).iterrows())
    return shown + (f"; and {len(rows) - 6} more" if len(rows) > 6 else "")


def claims_table(res: SweepResults) -> Table:
    """Each reduction the paper reports for IM: at how many points ours is a reduction too, and where
    not; the same for im_nc (ours) in im's place."""
    rows = []
    for (signal, metric, direction, better, baseline), paper_pct in PAPER_REDUCTIONS.items():
        wide = res.wide(signal, metric, direction)
        valid = reductions(wide, better, baseline).dropna()
        holds = valid > 0
        if not len(valid):
            where = "no point ran"
        elif holds.all():
            where = "holds everywhere"
        elif not holds.any():
            where = "fails everywhere"
        else:
            where = "fails at " + _where(res, wide, valid.index[~holds.to_numpy()])
        nc = reductions(wide, f"{better}_nc", baseline).dropna()
        rows.append(
            [
                f"{signal} {metric} {direction}, {better} vs {baseline}",
                fmt(paper_pct),
                f"{int(holds.sum())} / {len(valid)}",
                f"{100.0 * holds.mean():.1f}" if len(valid) else "–",
                fmt(valid.min()) if len(valid) else "–",
                fmt(valid.max()) if len(valid) else "–",
                where,
                f"{int((nc > 0).sum())} / {len(nc)}" if len(nc) else "–",
            ]
        )
    kind = "samples" if res.kind == "random" else "points"
    return Table(
        "claims",
        "The paper's claims across the sweep",
        [
            "claim (reduction by IM)",
            "paper [%]",
            f"holds at ({kind})",
            f"holds at [% of the {kind}]",
            "ours min [%]",
            "ours max [%]",
            "where it stops holding",
            "with im_nc: holds at",
        ],
        rows,
        f"A claim holds at a point when IM's reduction there is positive (the paper's direction); "
        f"{kind} where a run failed are left out.",
    )


#: plants listed per claim in the worst plants' table
WORST_SHOWN = 5


def worst_plants_table(res: SweepResults) -> Table | None:
    """A random sweep's worst plants for IM against BS: per claim of the paper that IM against BS makes,
    the samples where IM's reduction is lowest (most negative: IM loses most), with their drawn values."""
    rows = []
    for (signal, metric, direction, better, baseline), _ in PAPER_REDUCTIONS.items():
        if (better, baseline) != ("im", "bs"):
            continue
        wide = res.wide(signal, metric, direction)
        valid = reductions(wide, better, baseline).dropna().sort_values()
        for point in valid.index[:WORST_SHOWN]:
            drawn = ", ".join(f"{f.split('.')[-1]} = {fmt(wide.at[point, f])}" for f in res.fields)
            rows.append([f"{signal} {metric} {direction}", str(point), fmt(valid[point]), drawn])
    if not rows:
        return None
    return Table(
        "worst_plants",
        "The worst plants for IM against BS",
        ["claim", "sample", "reduction [%]", "the plant drawn"],
        rows,
        f"Per claim, the {WORST_SHOWN} samples where IM's reduction against BS is lowest (negative: IM is "
        "worse than BS on that plant); the values drawn for the plant, SI units.",
    )


def margins_table(res: SweepResults) -> Table:
    if res.margins is None:
        raise ValueError("margins_table: the sweep has no margins")
    rows = [
        [r.variant, r.status, fmt(r.margin), fmt(r.fails_at), fmt(r.bracket_rel), str(r.probes), fmt(r.epsilon_max)]
        for r in res.margins.itertuples()
    ]
    spec = res.manifest["sweep"]["margin"]
    return Table(
        "margins",
        f"Margin of {spec['field']} ({spec['criterion']['kind']})",
        ["variant", "status", "holds at", "fails at", "bracket (rel.)", "probes", "ε_max"],
        rows,
        f"Searched from {spec['passes_at']} (expected to hold) towards {spec['fails_at']}. "
        "ε_max is ε at the softest links where the criterion holds (stiffness scale only).",
    )


def failures_table(res: SweepResults) -> Table | None:
    failed = res.table[res.table["status"] != "ok"]
    if failed.empty:
        return None
    rows = [
        [
            str(r["point"]),
            r["variant"],
            ", ".join(f"{f} = {fmt(r[f])}" for f in res.fields),
            r["status"],
            str(r["reason"])[:300],
        ]
        for _, r in failed.head(MAX_FAILURE_ROWS).iterrows()
    ]
    note = f"{len(failed)} failed runs; the first {MAX_FAILURE_ROWS} shown." if len(failed) > MAX_FAILURE_ROWS else ""
    return Table("failures", "Runs that failed", ["point", "variant", "values", "status", "reason"], rows, note)


def sweep_tables(res: SweepResults) -> list[Table]:
    tables = [overview_table(res)]
    if res.kind == "margin" and res.margins is not None:
        tables.append(margins_table(res))
    elif res.kind == "random":
        worst = worst_plants_table(res)
        tables += [percentile_table(res), reduction_percentile_table(res), claims_table(res)]
        tables += [worst] if worst else []
    elif not res.table.empty:
        tables += [grid_table(res, *h) for h in HEADLINE] + [claims_table(res)]
    failures = failures_table(res)
    return tables + ([failures] if failures else [])
