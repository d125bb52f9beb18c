"""Results on disk: parquet tables, manifest, MCAP logs; written atomically.

``results/<study>/`` holds ``timeseries.parquet``, ``metrics.parquet``,
``comparisons.parquet``, ``paper_comparison.parquet``, ``manifest.json`` and one
``<variant>.mcap`` per successful run (:mod:`.outdir` says what a run may replace
and swaps the files in).  The run owns only the files it wrote:
the manifest lists them (``files``), and a later run replaces those and nothing
else.  Everything is first written to a staging folder inside the results folder
and then moved into place with signals held, so a failed, refused or interrupted
run leaves the previous results as they were.  Results are swapped in only when
at least one variant succeeded; the files of the previous run are then kept in
``<study>.previous/``, and anything else a user keeps in the folder (figures,
FMUs, notes, files of their own whatever their names) stays where it is.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from . import columns as C
from .columns import COMPARISON_COLUMNS, METRIC_COLUMNS, timeseries_columns
from .compiled import cache_root, source_hash
from .engine import VariantRun
from .mcaplog import write_mcaps
from .metrics import compare, study_metrics
from .modelinfo import model_info
from .outdir import (RUN_FILES, NothingToWrite, OutputError, check_output_dir, check_output_entries,  # noqa: F401
                     new_staging, run_file_names, signals_held, swap_in, write_error)
from .paper import paper_comparison
from .parameters import PlantParameters
from .spec import Study

PACKAGES = ("pm3rrr", "numpy", "scipy", "casadi", "pandas", "pyarrow", "pydantic", "mcap", "fmpy", "typer")

def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """Python's and the installed versions of :data:`PACKAGES` and ``extra`` ("not installed" if missing)."""
    out = {"python": platform.python_version()}
    for name in (*PACKAGES, *extra):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def write_parquet(frame: pd.DataFrame, path: Path, description: str, units: bool = False) -> None:
    """Parquet with a description and (for the time series) each column's unit in the schema metadata."""
    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = {**(table.schema.metadata or {}), b"pm3rrr.description": description.encode()}
    if units:
        meta[b"pm3rrr.units"] = json.dumps({c: C.unit_of(c) for c in frame.columns if c != "variant"}).encode()
    pq.write_table(table.replace_schema_metadata(meta), path)


def cached_model_info(plant: PlantParameters) -> dict:
    """:func:`~pm3rrr.study.modelinfo.model_info` of ``plant``, kept in the function cache beside the model's
    functions (keyed like them: the parameters and the model code), so a warm run does not build the
    plant again to list its frequencies (about 0.1 s).  A cache that cannot be written is passed over."""
    digest = hashlib.sha256(plant.model_dump_json().encode()).hexdigest()[:16]
    path = cache_root() / f"model_info-{digest}-{source_hash()}.json"
    try:
        return json.loads(path.read_bytes())
    except (OSError, ValueError):
        info = model_info(plant)
    try:
        atomic_write_bytes(path, json.dumps(info).encode())
    except OSError:
        pass
    return info


def _manifest(study: Study, runs: list[VariantRun], study_file: Path | str, files: list[str],
              not_run: list[str]) -> dict:
    return {
        "study": study.name,
        "study_file": str(study_file),
        "study_hash": study.digest(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "package_versions": package_versions(),
        "study_definition": study.model_dump(mode="json"),
        "model_info": cached_model_info(study.plant),
        "t_d_s": study.trajectory.duration_s,
        "t_stop_s": study.simulation.t_stop_s,
        "files": files,
        "interrupted": bool(not_run),
        "not_run": not_run,
        "variants": {
            r.name: {"status": r.status, "error": r.error, "failed_at_s": r.failed_at_s,
                     "label": r.spec.label, "kind": r.spec.kind, "reproduction": r.spec.reproduction,
                     "build_time_s": r.build_time_s, "compiled": r.compiled,
                     "solver": r.stats.as_dict() if r.stats else None}
            for r in runs
        },
    }


def _write_files(study: Study, runs: list[VariantRun], folder: Path, study_file: Path | str,
                 not_run: list[str]) -> list[str]:
    """Write every result file of ``runs`` into ``folder``; returns their names (manifest last)."""
    ok = [r for r in runs if r.status == "ok"]
    timeseries = pd.concat([r.timeseries for r in ok], ignore_index=True)
    files = run_file_names([r.name for r in ok])

    def tables_and_manifest() -> None:  # here, while other processes write the MCAP logs
        metrics = study_metrics(timeseries, study)
        comparisons = compare(metrics, [(c.better, c.baseline) for c in study.comparisons])
        write_parquet(timeseries, folder / "timeseries.parquet", "one row per output sample and variant; SI units",
                      units=True)
        write_parquet(metrics, folder / "metrics.parquet", "SPEC 6 metrics; value in the unit column (SI)")
        write_parquet(comparisons, folder / "comparisons.parquet", "reduction % = (baseline - better) / baseline * 100")
        write_parquet(paper_comparison(metrics), folder / "paper_comparison.parquet", "paper (SPEC 7) versus ours")
        manifest = _manifest(study, runs, study_file, files, not_run)
        (folder / RUN_FILES[-1]).write_text(json.dumps(manifest, indent=2))

    write_mcaps([(folder / f"{r.name}.mcap", r.timeseries) for r in ok], study.plant.derived(),
                meanwhile=tables_and_manifest)
    return files


def write_results(study: Study, runs: list[VariantRun], out_dir: Path, study_file: Path | str = "",
                  not_run: list[str] | None = None) -> Path:
    """Write all results of ``runs`` into ``out_dir`` atomically; returns ``out_dir``.

    ``not_run`` names variants an interruption left out (recorded in the manifest).
    Raises :class:`NothingToWrite` (nothing touched) when no run succeeded and
    :class:`OutputError` when the folder may not or cannot be written (the previous
    results stay as they were)."""
    out_dir = Path(out_dir)
    ok = [r.name for r in runs if r.status == "ok"]
    if not ok:
        raise NothingToWrite(f"no variant succeeded, so nothing was written; the previous results in {out_dir} "
                             "(if any) are as they were. Fix: see the errors above")
    out_dir = check_output_dir(out_dir, ok)
    staging = new_staging(out_dir)
    try:
        files = _write_files(study, runs, staging, study_file, not_run or [])
        with signals_held():
            swap_in(staging, out_dir, files)
    except OSError as exc:
        raise write_error(out_dir, exc) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir


# --- reading a results folder (plots, reports, compare) ---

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


class ResultsError(ValueError):
    """A results directory that cannot be read; the message names the file and the fix."""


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
        raise ResultsError(f"{directory}: no such results directory; {FIX} "
                           "(results land in results/<study>/)")
    results = Results(directory=directory, manifest=_read_manifest(directory))
    try:
        check_output_entries(directory)
    except OutputError as exc:
        raise ResultsError(str(exc)) from None
    for key in tables:
        setattr(results, key, _read_table(directory, key))
    if results.timeseries is not None and not results.ok_variants():
        raise ResultsError(f"{directory / TABLE_FILES['timeseries'][0]}: no variant that ran (status ok) has "
                           f"rows; see the errors in {directory / MANIFEST_FILE} and {FIX}")
    return results


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path``, then move it into place (os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
