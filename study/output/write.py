"""Writing a run's results: parquet tables, manifest, MCAP logs, all swapped in at once.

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
import shutil
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.model.parameters import PlantParameters
from pm3rrr.study.run.engine import VariantRun
from pm3rrr.study.systems.cache import cache_root, source_hash

from .files import atomic_write_bytes, package_versions, write_parquet
from .mcaplog import LAYOUT_FILE, foxglove_layout, write_mcaps
from .metrics import compare, study_metrics
from .outdir import (
    RUN_FILES,
    NothingToWrite,
    check_output_dir,
    new_staging,
    run_file_names,
    signals_held,
    swap_in,
    write_error,
)
from .paper import paper_comparison


def cached_model_info(plant: PlantParameters) -> dict:
    """:func:`~pm3rrr.study.model.modelinfo.model_info` of ``plant``, kept in the function cache beside the model's
    functions (keyed like them: the parameters and the model code), so a warm run does not build the
    plant again to list its frequencies (about 0.1 s).  A cache that cannot be written is passed over."""
    digest = hashlib.sha256(plant.model_dump_json().encode()).hexdigest()[:16]
    path = cache_root() / f"model_info-{digest}-{source_hash()}.json"
    info = _read_model_info(path)
    if info is None:
        from pm3rrr.study.model.modelinfo import model_info  # scipy's eigensolvers: only when not cached

        info = model_info(plant)
        record = {"model_info": info, "sha256": _info_sha(info)}
        try:
            atomic_write_bytes(path, json.dumps(record).encode())
        except OSError:
            pass
    return info


#: the keys :func:`~pm3rrr.study.model.modelinfo.model_info` returns (a cached record must have them all)
MODEL_INFO_KEYS = frozenset(
    {
        "derived",
        "structure",
        "clamped_link_hz",
        "sources",
        "home_pose",
        "home_motor_angles_deg",
        "home_condition_number",
        "frequencies_motors_locked_hz",
        "frequencies_motors_free_hz",
    }
)


def _info_sha(info: dict) -> str:
    return hashlib.sha256(json.dumps(info, sort_keys=True).encode()).hexdigest()


def _read_model_info(path: Path) -> dict | None:
    """The cached model info at ``path`` if the record is whole: a JSON object whose ``model_info`` is
    an object with every key and whose SHA-256 matches (an edited, torn or foreign file: None, so it
    is computed again and replaced)."""
    try:
        record = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict):
        return None
    info = record.get("model_info")
    if not isinstance(info, dict) or set(info) != MODEL_INFO_KEYS or record.get("sha256") != _info_sha(info):
        return None
    return info


def _manifest(
    study: Study, runs: list[VariantRun], study_file: Path | str, files: list[str], not_run: list[str]
) -> dict:
    return {
        "study": study.name,
        "study_file": str(study_file),
        "study_hash": study.digest(),
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "package_versions": package_versions(),
        "study_definition": study.model_dump(mode="json"),
        "model_info": cached_model_info(study.plant),
        "t_d_s": study.trajectory.duration_s,
        "t_stop_s": study.simulation.t_stop_s,
        "files": files,
        "interrupted": bool(not_run),
        "not_run": not_run,
        "variants": {
            r.name: {
                "status": r.status,
                "error": r.error,
                "failed_at_s": r.failed_at_s,
                "label": r.spec.label,
                "kind": r.spec.kind,
                "reproduction": r.spec.reproduction,
                "build_time_s": r.build_time_s,
                "compiled": r.compiled,
                "evaluation": r.evaluation,  # how it was integrated and evaluated (engine.evaluation)
                "solver": r.stats.as_dict() if r.stats else None,
            }
            for r in runs
        },
    }


def _write_files(
    study: Study, runs: list[VariantRun], folder: Path, study_file: Path | str, not_run: list[str]
) -> list[str]:
    """Write every result file of ``runs`` into ``folder``; returns their names (manifest last)."""
    ok = [r for r in runs if r.status == "ok"]
    timeseries = pd.concat([r.timeseries for r in ok], ignore_index=True)
    files = run_file_names([r.name for r in ok])

    metrics = study_metrics(timeseries, study)
    comparisons = compare(metrics, [(c.better, c.baseline) for c in study.comparisons])
    write_parquet(
        timeseries, folder / "timeseries.parquet", "one row per output sample and variant; SI units", units=True
    )
    write_parquet(metrics, folder / "metrics.parquet", "SPEC 6 metrics; value in the unit column (SI)")
    write_parquet(comparisons, folder / "comparisons.parquet", "reduction % = (baseline - better) / baseline * 100")
    write_parquet(paper_comparison(metrics), folder / "paper_comparison.parquet", "paper (SPEC 7) versus ours")
    (folder / LAYOUT_FILE).write_text(json.dumps(foxglove_layout(), indent=1))
    metadata = {
        "study": study.name,
        "study_hash": study.digest(),
        "pm3rrr_version": package_versions()["pm3rrr"],
        "study_file": str(study_file),
    }
    write_mcaps([(folder / f"{r.name}.mcap", r.timeseries) for r in ok], study.plant.derived(), metadata=metadata)
    manifest = _manifest(study, runs, study_file, files, not_run)
    (folder / RUN_FILES[-1]).write_text(json.dumps(manifest, indent=2))
    return files


def write_results(
    study: Study, runs: list[VariantRun], out_dir: Path, study_file: Path | str = "", not_run: list[str] | None = None
) -> Path:
    """Write all results of ``runs`` into ``out_dir`` atomically; returns ``out_dir``.

    ``not_run`` names variants an interruption left out (recorded in the manifest).
    Raises :class:`NothingToWrite` (nothing touched) when no run succeeded and
    :class:`OutputError` when the folder may not or cannot be written (the previous
    results stay as they were)."""
    out_dir = Path(out_dir)
    ok = [r.name for r in runs if r.status == "ok"]
    if not ok:
        raise NothingToWrite(
            f"no variant succeeded, so nothing was written; the previous results in {out_dir} "
            "(if any) are as they were. Fix: see the errors above"
        )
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
