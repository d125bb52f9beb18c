"""Results on disk: parquet tables, manifest, MCAP logs; written atomically.

``results/<study>/`` holds ``timeseries.parquet``, ``metrics.parquet``,
``comparisons.parquet``, ``paper_comparison.parquet``, ``manifest.json`` and one
``<variant>.mcap`` per successful run.  Everything is first written to a
temporary sibling folder and then swapped in, so a failed or interrupted run
leaves the previous results as they were; the previous results are kept as
``<study>.previous/``, and anything else a user keeps in the folder (figures,
FMUs, notes) is carried over.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from . import columns as C
from .engine import VariantRun
from .mcaplog import write_mcap
from .metrics import compare, study_metrics
from .modelinfo import model_info
from .paper import paper_comparison
from .spec import Study

RUN_FILES = ("timeseries.parquet", "metrics.parquet", "comparisons.parquet", "paper_comparison.parquet",
             "manifest.json")
PACKAGES = ("pm3rrr", "numpy", "scipy", "casadi", "pandas", "pyarrow", "pydantic", "mcap", "fmpy", "typer")


class ResultsError(ValueError):
    """A results folder that cannot be read; the message names the file and the fix."""


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _write_parquet(frame: pd.DataFrame, path: Path, description: str) -> None:
    table = pa.Table.from_pandas(frame, preserve_index=False)
    units = {c: C.unit_of(c) for c in frame.columns if c not in ("variant",)}
    meta = {**(table.schema.metadata or {}), b"pm3rrr.description": description.encode(),
            b"pm3rrr.units": json.dumps(units).encode()}
    pq.write_table(table.replace_schema_metadata(meta), path)


def _comparison_pairs(study: Study) -> list[tuple[str, str]]:
    pairs = [(c.better, c.baseline) for c in study.comparisons]
    return pairs


def write_results(study: Study, runs: list[VariantRun], out_dir: Path, study_file: Path | str = "") -> Path:
    """Write all results of ``runs`` into ``out_dir`` atomically; returns ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    ok = [r for r in runs if r.status == "ok"]
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; results are ordinary folders
    try:
        frames = [r.timeseries for r in ok]
        timeseries = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=C.timeseries_columns())
        metrics = study_metrics(timeseries, study) if frames else pd.DataFrame(columns=C.METRIC_COLUMNS)
        comparisons = compare(metrics, _comparison_pairs(study))
        paper = paper_comparison(metrics)
        _write_parquet(timeseries, tmp / "timeseries.parquet", "one row per output sample and variant; SI units")
        _write_parquet(metrics, tmp / "metrics.parquet", "SPEC 6 metrics; value in the unit column (SI)")
        _write_parquet(comparisons, tmp / "comparisons.parquet", "reduction % = (baseline - better) / baseline * 100")
        _write_parquet(paper, tmp / "paper_comparison.parquet", "paper (SPEC 7) versus ours")
        derived = study.plant.derived()
        for r in ok:
            write_mcap(tmp / f"{r.name}.mcap", r.timeseries, derived)
        manifest = {
            "study": study.name,
            "study_file": str(study_file),
            "study_hash": study.digest(),
            "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "package_versions": package_versions(),
            "study_definition": study.model_dump(mode="json"),
            "model_info": model_info(study.plant),
            "t_d_s": study.trajectory.duration_s,
            "t_stop_s": study.simulation.t_stop_s,
            "variants": {
                r.name: {"status": r.status, "error": r.error, "failed_at_s": r.failed_at_s,
                         "label": r.spec.label, "kind": r.spec.kind, "reproduction": r.spec.reproduction,
                         "build_time_s": r.build_time_s,
                         "solver": r.stats.as_dict() if r.stats else None}
                for r in runs
            },
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
        _swap_in(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _swap_in(tmp: Path, out_dir: Path) -> None:
    """Replace ``out_dir`` by ``tmp``, keeping the old one as ``<name>.previous`` and the user's extra files."""
    if out_dir.exists():
        for entry in out_dir.iterdir():
            ours = entry.name in RUN_FILES or entry.suffix == ".mcap"
            if not ours and not (tmp / entry.name).exists():
                shutil.copytree(entry, tmp / entry.name) if entry.is_dir() else shutil.copy2(entry, tmp / entry.name)
        previous = out_dir.with_name(out_dir.name + ".previous")
        if previous.exists():
            shutil.rmtree(previous)
        os.replace(out_dir, previous)
    os.replace(tmp, out_dir)


def load_results(results_dir: Path | str) -> dict:
    """Read a results folder: manifest dict and the four tables."""
    results_dir = Path(results_dir)
    manifest_path = results_dir / "manifest.json"
    if not manifest_path.is_file():
        raise ResultsError(f"{manifest_path}: not found. Fix: run `pm3rrr run STUDY.yaml` first, "
                           "or give the folder it wrote (results/<study>)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as exc:
        raise ResultsError(f"{manifest_path}: not valid JSON ({exc}). Fix: run the study again") from None
    out = {"manifest": manifest}
    for name in RUN_FILES[:-1]:
        path = results_dir / name
        if not path.is_file():
            raise ResultsError(f"{path}: not found. Fix: run the study again to regenerate the folder")
        out[name.removesuffix(".parquet")] = pd.read_parquet(path)
    return out
