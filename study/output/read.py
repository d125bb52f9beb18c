"""Reading a results folder (plots, reports, compare): the manifest and the tables, checked.

Imports no CasADi, so ``pm3rrr report``, ``plot`` and ``compare`` start quickly.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pm3rrr.study.run.columns import COMPARISON_COLUMNS, METRIC_COLUMNS, timeseries_columns

from .outdir import OutputError, ResultsError, check_output_entries

PAPER_COMPARISON_COLUMNS = ["quantity", "paper", "ours", "agrees", "note"]
TABLE_FILES = {
    "timeseries": ("timeseries.parquet", timeseries_columns()),
    "metrics": ("metrics.parquet", METRIC_COLUMNS),
    "comparisons": ("comparisons.parquet", COMPARISON_COLUMNS),
    "paper_comparison": ("paper_comparison.parquet", PAPER_COMPARISON_COLUMNS),
}
NONEMPTY_TABLES = ("timeseries", "metrics")  # comparisons are empty when a run has one variant
MANIFEST_FILE = "manifest.json"
MANIFEST_KEYS = ("study", "variants", "t_d_s", "t_stop_s")
FIX = "run `pm3rrr run STUDY.yaml` to (re)create the results directory"


@dataclass
class Results:
    """The tables and manifest of one results directory (tables not asked for are None)."""

    directory: Path
    manifest: dict
    timeseries: pd.DataFrame | None = None
    metrics: pd.DataFrame | None = None
    comparisons: pd.DataFrame | None = None
    paper_comparison: pd.DataFrame | None = None
    _frames: dict[str, pd.DataFrame] = field(default_factory=dict, repr=False)

    @property
    def study(self) -> str:
        return str(self.manifest["study"])

    @property
    def t_d(self) -> float:
        return float(self.manifest["t_d_s"])

    @property
    def t_stop(self) -> float:
        return float(self.manifest["t_stop_s"])

    def variant_info(self, variant: str) -> dict:
        return self.manifest["variants"].get(variant, {})

    def label(self, variant: str) -> str:
        return str(self.variant_info(variant).get("label") or variant)

    def is_reproduction(self, variant: str) -> bool:
        return bool(self.variant_info(variant).get("reproduction", True))

    def all_variants(self) -> list[str]:
        """Every variant the manifest names, in its order."""
        return list(self.manifest["variants"])

    def ok_variants(self) -> list[str]:
        """Variants that ran (status ok) and have time-series rows, in the manifest's order."""
        present = set(self.timeseries["variant"].unique()) if self.timeseries is not None else set()
        names = [v for v in self.all_variants() if self.variant_info(v).get("status") == "ok"]
        return [v for v in names if self.timeseries is None or v in present]

    def frame(self, variant: str) -> pd.DataFrame:
        if variant not in self._frames:
            if self.timeseries is None:
                raise ResultsError(f"{self.directory}: the time series was not read; {FIX}")
            sel = self.timeseries[self.timeseries["variant"] == variant]
            self._frames[variant] = sel.sort_values("t_s")
        return self._frames[variant]


def _read_table(directory: Path, key: str) -> pd.DataFrame:
    name, columns = TABLE_FILES[key]
    path = directory / name
    if not path.is_file():
        raise ResultsError(f"{path}: missing; {FIX}")
    try:
        table = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise ResultsError(f"{path}: not a readable parquet file ({exc}); {FIX}") from exc
    missing = [c for c in columns if c not in table.columns]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise ResultsError(f"{path}: missing columns {shown} (schema: study/columns.py); {FIX}")
    if table.empty and key in NONEMPTY_TABLES:
        raise ResultsError(f"{path}: has no rows; {FIX}")
    return table


def _read_manifest(directory: Path) -> dict:
    path = directory / MANIFEST_FILE
    if not path.is_file():
        raise ResultsError(f"{path}: missing; {FIX}")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ResultsError(f"{path}: not valid JSON ({exc}); {FIX}") from exc
    if not isinstance(manifest, dict):
        raise ResultsError(f"{path}: must hold a JSON object; {FIX}")
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise ResultsError(f"{path}: missing keys {', '.join(missing)}; {FIX}")
    variants = manifest["variants"]
    if not isinstance(variants, dict) or not variants or not all(isinstance(v, dict) for v in variants.values()):
        raise ResultsError(f"{path}: 'variants' must map each variant name to its run record (an object); {FIX}")
    for key in ("t_d_s", "t_stop_s"):
        value = manifest[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ResultsError(f"{path}: '{key}' must be a positive number of seconds, not {value!r}; {FIX}")
    if not isinstance(manifest["study"], str):
        raise ResultsError(f"{path}: 'study' must be the study's name (a string); {FIX}")
    return manifest


#: What compare / plot / report write into a results folder, and of which type each must be.
def load_results(results_dir: Path | str, tables=tuple(TABLE_FILES)) -> Results:
    """Read the manifest and the given tables of ``results_dir``; ResultsError names what is wrong."""
    directory = Path(results_dir)
    if not directory.is_dir():
        raise ResultsError(f"{directory}: no such results directory; {FIX} (results land in results/<study>/)")
    results = Results(directory=directory, manifest=_read_manifest(directory))
    try:
        check_output_entries(directory)
    except OutputError as exc:
        raise ResultsError(str(exc)) from None
    for key in tables:
        setattr(results, key, _read_table(directory, key))
    if results.timeseries is not None and not results.ok_variants():
        raise ResultsError(
            f"{directory / TABLE_FILES['timeseries'][0]}: no variant that ran (status ok) has "
            f"rows; see the errors in {directory / MANIFEST_FILE} and {FIX}"
        )
    return results
