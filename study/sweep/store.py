"""A sweep's folder on disk: the runs dataset, the time series, the manifest; written atomically.

``<out>/runs.parquet/`` is a parquet dataset of part files, one written (to a hidden temporary
name, then renamed) each time a batch of runs finishes, so an interruption or a killed process
loses at most the runs not yet flushed and never leaves half a file: readers (pandas, pyarrow,
DuckDB) skip the hidden names.  One row per (point, variant) run with the columns of
:data:`~pm3rrr.study.sweep.task.RUN_COLUMNS`, the swept fields (named by their path) and every
metric.  ``<out>/timeseries/<variant>-<key>.parquet`` holds a run's time series (``--timeseries``
only); ``<out>/manifest.json`` the sweep definition, the base study, versions, the cluster and
the list of planned runs; a margin sweep adds ``<out>/margins.parquet``.

Nothing is deleted: a repeated sweep adds parts; a run is found again by its key.
"""

from __future__ import annotations

import json
import math
import os
import uuid
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pm3rrr.study.output.files import atomic_write_bytes, package_versions, write_parquet
from pm3rrr.study.output.outdir import OutputError, ResultsError

from .task import COUNT_COLUMNS, RUN_COLUMNS, STABILITY_COLUMNS, TORQUE_COLUMNS, metric_names

RUNS_DIR = "runs.parquet"
TIMESERIES_DIR = "timeseries"
MANIFEST = "manifest.json"
MARGINS_FILE = "margins.parquet"
SWEEP_KIND = "sweep"  # manifest["kind"]; a `pm3rrr run` manifest has none
#: the columns every part must have (a foreign parquet file in runs.parquet/ is refused by name)
KEY_COLUMNS = ("run_key", "point", "variant", "status")
REUSED_STATUSES = ("ok", "failed")  # a run that raised ("error") is run again
SWEEP_PACKAGES = ("dask", "distributed")
STRING_COLUMNS = {
    "run_key": "string",
    "variant": "string",
    "kind": "string",
    "status": "string",
    "reason": "string",
    "worker": "string",
    "evaluation": "string",
    "compiled": "boolean",
    "point": "int64",
    **{c: "Int64" for c in COUNT_COLUMNS},
}  # every other column is float64


def sweep_versions() -> dict[str, str]:
    return package_versions(SWEEP_PACKAGES)


def is_sweep_folder(directory: Path | str) -> bool:
    """Whether ``directory`` holds a sweep's manifest (`pm3rrr report` / `compare` branch on it)."""
    try:
        manifest = json.loads((Path(directory) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and manifest.get("kind") == SWEEP_KIND


def check_sweep_dir(out_dir: Path | str, study_name: str | None = None) -> Path:
    """Check before running that a sweep may write ``out_dir`` (new, or a sweep's; with ``study_name``,
    a sweep of that study: another study's runs would mix into one dataset); returns it resolved."""
    out_dir = Path(out_dir).expanduser().resolve()
    fix = "Fix: choose another --out"
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: exists and is not a folder. {fix}")
    if (out_dir / MANIFEST).exists() and not is_sweep_folder(out_dir):
        raise OutputError(
            f"{out_dir / MANIFEST}: is not a sweep's manifest (results of `pm3rrr run`, or a file of "
            f"yours), and a sweep does not mix with them. {fix}"
        )
    if study_name is not None and (out_dir / MANIFEST).exists():
        held = json.loads((out_dir / MANIFEST).read_text(encoding="utf-8")).get("study")
        if held != study_name:
            raise OutputError(
                f"{out_dir}: holds the sweep of the study {held!r}; the runs of {study_name!r} would mix "
                f"with its runs in one dataset. {fix} (or give the study the name {held!r} if it "
                "continues that sweep)"
            )
    for name in (RUNS_DIR, TIMESERIES_DIR):
        path = out_dir / name
        if os.path.lexists(path) and (path.is_symlink() or not path.is_dir()):
            raise OutputError(
                f"{path}: exists and is not a folder, so the sweep cannot write its runs there. "
                f"Fix: move or rename it, or choose another --out"
            )
    target = out_dir
    while not target.exists() and target != target.parent:
        target = target.parent
    if not os.access(target, os.W_OK | os.X_OK):
        raise OutputError(f"{target}: not writable, so the sweep cannot write {out_dir}. {fix}, or make it writable")
    return out_dir


def _part_files(runs_dir: Path) -> list[Path]:
    return sorted(p for p in runs_dir.glob("*.parquet") if not p.name.startswith((".", "_")))


def read_runs(out_dir: Path | str) -> pd.DataFrame:
    """Every stored row of the folder (all parts; a key run twice keeps its latest row)."""
    runs_dir = Path(out_dir) / RUNS_DIR
    frames = []
    for part in _part_files(runs_dir) if runs_dir.is_dir() else []:
        try:
            frame = pd.read_parquet(part)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise ResultsError(
                f"{part}: not a readable parquet file ({exc}). Fix: move it away and run the sweep "
                "again (its runs are run again)"
            ) from exc
        missing = [c for c in KEY_COLUMNS if c not in frame.columns]
        if missing:
            raise ResultsError(
                f"{part}: not a part of a pm3rrr sweep (it has no column {', '.join(missing)}). "
                f"Fix: move it out of {runs_dir} (the folder holds only the sweep's parts)"
            )
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=RUN_COLUMNS)
    table = pd.concat([f for f in frames if not f.empty] or frames, ignore_index=True)
    return table.drop_duplicates(["run_key", "point", "variant"], keep="last").reset_index(drop=True)


def finished_runs(out_dir: Path | str) -> dict[str, dict]:
    """Stored runs that a repeated sweep reuses, by key: status ok or failed (not error)."""
    table = read_runs(out_dir)
    table = table[table["status"].isin(REUSED_STATUSES)]
    return {row["run_key"]: row for row in table.drop_duplicates("run_key", keep="last").to_dict("records")}


class SweepStore:
    """Writes a sweep's rows in parts as they come, its time series and its manifest."""

    def __init__(self, out_dir: Path, fields: list[str], flush_every: int = 25):
        self.out_dir = Path(out_dir)
        self.fields = list(fields)
        self.columns = [*RUN_COLUMNS, *self.fields, *metric_names(), *TORQUE_COLUMNS, *STABILITY_COLUMNS]
        self.flush_every = flush_every
        self._pending: list[dict] = []
        self._token = f"{datetime.now(UTC):%Y%m%dT%H%M%S}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._parts = 0
        self.rows_written = 0

    def add(self, row: dict) -> None:
        """Queue a row; writes a part when ``flush_every`` rows are queued."""
        self._pending.append(row)
        if len(self._pending) >= self.flush_every:
            self.flush()

    def flush(self) -> Path | None:
        """Write the queued rows as one part file (atomically); returns its path (None: nothing queued)."""
        if not self._pending:
            return None
        frame = pd.DataFrame(self._pending)
        for column in self.columns:
            if column not in frame:
                frame[column] = math.nan
        # one schema for every part (a column of None alone would be typed null), so the folder
        # reads as one dataset: pd.read_parquet("runs.parquet")
        frame = frame[self.columns].astype({c: STRING_COLUMNS.get(c, "float64") for c in self.columns})
        self._parts += 1
        path = self.out_dir / RUNS_DIR / f"part-{self._token}-{self._parts:05d}.parquet"
        sink = pa.BufferOutputStream()
        table = pa.Table.from_pandas(frame, preserve_index=False)
        meta = {
            **(table.schema.metadata or {}),
            b"pm3rrr.description": b"one row per sweep run (point x variant): status, solver statistics, "
            b"metrics (SI, unit in the name)",
        }
        pq.write_table(table.replace_schema_metadata(meta), sink)
        atomic_write_bytes(path, sink.getvalue().to_pybytes())
        self.rows_written += len(self._pending)
        self._pending = []
        return path

    def write_timeseries(self, variant: str, key: str, frame: pd.DataFrame) -> Path:
        folder = self.out_dir / TIMESERIES_DIR
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{variant}-{key[:16]}.parquet"
        tmp = folder / f".{path.name}.{uuid.uuid4().hex[:6]}.tmp"
        try:
            write_parquet(frame, tmp, "one run's time series; SI units", units=True)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        return path

    def write_margins(self, frame: pd.DataFrame) -> Path:
        sink = pa.BufferOutputStream()
        pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), sink)
        return atomic_write_bytes(self.out_dir / MARGINS_FILE, sink.getvalue().to_pybytes())

    def write_manifest(self, manifest: dict) -> Path:
        """Write the manifest; the plans of earlier, different sweeps into this folder (another sweep
        section or base study) are kept under ``previous_plans``, oldest first, so none is forgotten
        (their runs stay in runs.parquet; the report shows the current plan)."""
        manifest = {
            "kind": SWEEP_KIND,
            **manifest,
            "updated_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "package_versions": sweep_versions(),
        }
        manifest["previous_plans"] = previous_plans(self.out_dir, manifest)
        return atomic_write_bytes(self.out_dir / MANIFEST, json.dumps(manifest, indent=2, default=str).encode())


#: what the manifest keeps of an earlier plan
PLAN_KEYS = ("sweep", "sweep_kind", "base_study_hash", "fields", "variants", "updated_utc", "counts", "planned")


def previous_plans(out_dir: Path, manifest: dict) -> list[dict]:
    """The earlier plans of the folder's manifest, with its current plan added when ``manifest``
    plans another sweep (a different section or base study)."""
    try:
        old = json.loads((Path(out_dir) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return []
    if not isinstance(old, dict) or old.get("kind") != SWEEP_KIND:
        return []
    earlier = [p for p in old.get("previous_plans", []) if isinstance(p, dict)]
    same = (old.get("sweep"), old.get("base_study_hash")) == (manifest.get("sweep"), manifest.get("base_study_hash"))
    return earlier if same else [*earlier, {k: old.get(k) for k in PLAN_KEYS}]


def read_manifest(out_dir: Path | str) -> dict:
    path = Path(out_dir) / MANIFEST
    fix = "run `pm3rrr sweep STUDY.yaml --out FOLDER` to (re)create it"
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing; {fix}") from None
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: not readable JSON ({exc}); {fix}") from None
    if not isinstance(manifest, dict) or manifest.get("kind") != SWEEP_KIND:
        raise ResultsError(f"{path}: not a sweep's manifest; {fix}")
    for key in ("study", "sweep", "fields", "variants", "planned"):
        if key not in manifest:
            raise ResultsError(f"{path}: missing key {key!r}; {fix}")
    return manifest


def current_table(out_dir: Path | str, manifest: dict | None = None) -> pd.DataFrame:
    """One row per planned run of the folder's current sweep (from the runs reused or run), in plan
    order, with the current point numbers and field values; planned runs without a row are left out."""
    manifest = manifest or read_manifest(out_dir)
    stored = read_runs(out_dir)
    if stored.empty:
        return stored
    latest = stored.drop_duplicates("run_key", keep="last").set_index("run_key")
    rows = []
    for entry in manifest["planned"]:
        key = entry["key"]
        if key in latest.index:
            row = latest.loc[key].to_dict()
            row.update(run_key=key, point=entry["point"], variant=entry["variant"], **entry.get("values", {}))
            rows.append(row)
    columns = (
        [c for c in stored.columns if c in RUN_COLUMNS]
        + list(manifest["fields"])
        + metric_names()
        + TORQUE_COLUMNS
        + [c for c in STABILITY_COLUMNS if c in stored.columns]
    )
    table = pd.DataFrame(rows)
    for column in columns:
        if column not in table:
            table[column] = math.nan
    return table[columns]
