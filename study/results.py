"""Results on disk: parquet tables, manifest, MCAP logs; written atomically.

``results/<study>/`` holds ``timeseries.parquet``, ``metrics.parquet``,
``comparisons.parquet``, ``paper_comparison.parquet``, ``manifest.json`` and one
``<variant>.mcap`` per successful run.  The run owns only the files it wrote:
the manifest lists them (``files``), and a later run replaces those and nothing
else.  Everything is first written to a staging folder inside the results folder
and then moved into place with signals held, so a failed, refused or interrupted
run leaves the previous results as they were.  Results are swapped in only when
at least one variant succeeded; the files of the previous run are then kept in
``<study>.previous/``, and anything else a user keeps in the folder (figures,
FMUs, notes, files of their own whatever their names) stays where it is.
"""
from __future__ import annotations

import json
import math
import os
import platform
import shutil
import signal
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from . import columns as C
from .columns import COMPARISON_COLUMNS, METRIC_COLUMNS, timeseries_columns
from .engine import VariantRun
from .mcaplog import write_mcap
from .metrics import compare, study_metrics
from .modelinfo import model_info
from .paper import paper_comparison
from .spec import Study

RUN_FILES = ("timeseries.parquet", "metrics.parquet", "comparisons.parquet", "paper_comparison.parquet",
             "manifest.json")
PACKAGES = ("pm3rrr", "numpy", "scipy", "casadi", "pandas", "pyarrow", "pydantic", "mcap", "fmpy", "typer")
STAGING_PREFIX = ".pm3rrr-staging-"  # + "<pid>-<random>": a run's unfinished writes
PREVIOUS_SUFFIX = ".previous"
NAME_MAX = 255  # bytes in one file name (Linux, macOS)
PATH_MAX = 4000  # bytes in a path, with room for the file names below it
_NAME_ROOM = len(PREVIOUS_SUFFIX) + len(STAGING_PREFIX) + 24  # staging and previous names built from it


class OutputError(ValueError):
    """A results folder the run may not or cannot write; the message names the path and the fix.

    ``bad_input`` is True when the user can fix it before running (exit 2), False
    for a failure while writing (exit 1)."""

    def __init__(self, message: str, bad_input: bool = True):
        super().__init__(message)
        self.bad_input = bad_input


class NothingToWrite(OutputError):
    """No variant succeeded: the previous results are left as they were."""

    def __init__(self, message: str):
        super().__init__(message, bad_input=False)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _write_parquet(frame: pd.DataFrame, path: Path, description: str, units: bool = False) -> None:
    """Parquet with a description and (for the time series) each column's unit in the schema metadata."""
    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = {**(table.schema.metadata or {}), b"pm3rrr.description": description.encode()}
    if units:
        meta[b"pm3rrr.units"] = json.dumps({c: C.unit_of(c) for c in frame.columns if c != "variant"}).encode()
    pq.write_table(table.replace_schema_metadata(meta), path)


# --- which files a run owns -------------------------------------------------

def run_file_names(variants: list[str]) -> list[str]:
    """The files a run with these successful variants writes (manifest last)."""
    return [*RUN_FILES[:-1], *(f"{v}.mcap" for v in variants), RUN_FILES[-1]]


def owned_files(out_dir: Path) -> set[str]:
    """Files of ``out_dir`` a previous run wrote, as its manifest lists them (empty if there is none).

    Manifests of older versions have no list; theirs are the run files and the
    MCAP logs of the variants they record as ok."""
    try:
        manifest = json.loads((Path(out_dir) / RUN_FILES[-1]).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    if not isinstance(manifest, dict) or "study_hash" not in manifest:
        return set()
    files = manifest.get("files")
    if isinstance(files, list):
        return {f for f in files if isinstance(f, str) and f == Path(f).name}
    variants = manifest.get("variants")
    ok = [v for v, info in variants.items() if isinstance(info, dict) and info.get("status") == "ok"] \
        if isinstance(variants, dict) else []
    return set(run_file_names(ok))


def _writable_ancestor(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_output_dir(out_dir: Path | str, variants: list[str]) -> Path:
    """Check before solving that a run of ``variants`` may write ``out_dir``; returns it resolved.

    Refuses (OutputError) a path that is a file, too long, not writable, or that
    holds a file the run would write but did not write before (a user's)."""
    out_dir = Path(out_dir).expanduser().resolve()
    fix = "Fix: choose another --out"
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"{out_dir}: exists and is not a folder. {fix} (a folder, new or from a previous run)")
    if len(out_dir.name.encode()) + _NAME_ROOM > NAME_MAX or len(str(out_dir).encode()) > PATH_MAX:
        raise OutputError(f"{out_dir}: the folder name is too long for the file system (at most "
                          f"{NAME_MAX - _NAME_ROOM} bytes, path at most {PATH_MAX}). {fix} with a shorter name")
    for target in (_writable_ancestor(out_dir), _writable_ancestor(out_dir.parent)):
        if not os.access(target, os.W_OK | os.X_OK):
            raise OutputError(f"{target}: not writable, so results cannot be written to {out_dir}. "
                              f"{fix}, or make {target} writable")
    previous = out_dir.with_name(out_dir.name + PREVIOUS_SUFFIX)
    if os.path.lexists(previous) and (previous.is_symlink() or not previous.is_dir()):
        raise OutputError(f"{previous}: exists and is not a folder, so the previous results cannot be kept there. "
                          "Fix: move or rename it, or choose another --out")
    if out_dir.is_dir():
        _check_not_users(out_dir, run_file_names(variants))
        check_output_entries(out_dir)
    return out_dir


def _check_not_users(out_dir: Path, names: list[str]) -> None:
    """Each file the run would replace must be a regular file a previous run listed."""
    owned = owned_files(out_dir)
    for name in names:
        path = out_dir / name
        if not os.path.lexists(path):
            continue
        if name not in owned or path.is_symlink() or not path.is_file():
            raise OutputError(f"{path}: not written by a previous run (not a file listed in {out_dir / RUN_FILES[-1]})"
                              f"; the run does not replace files of yours. Fix: move or rename it, or choose "
                              "another --out")


# --- writing ----------------------------------------------------------------

@contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM (delivered afterwards) while files are moved into place."""
    held = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    except (AttributeError, ValueError, OSError):  # not the main thread, or no pthread_sigmask
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _keep_prefix(out_dir: Path) -> str:
    return f".{out_dir.name}{PREVIOUS_SUFFIX}-keep-"


def _trash_prefix(out_dir: Path) -> str:
    return f".{out_dir.name}{PREVIOUS_SUFFIX}-trash-"


def _is_stale(entry: Path, prefixes: tuple[str, ...]) -> bool:
    """A folder named ``<prefix><pid>-...`` whose process is gone."""
    if not entry.is_dir() or entry.is_symlink():
        return False
    for prefix in prefixes:
        if entry.name.startswith(prefix):
            pid = entry.name[len(prefix):].split("-", 1)[0]
            return pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid))
    return False


def _is_legacy_temporary(entry: Path, name: str) -> bool:
    """``.<name>.XXXXXXXX`` of versions before the staging folder, holding only run files."""
    tail = entry.name[len(name) + 2:]
    if not entry.name.startswith(f".{name}.") or len(tail) != 8 or not entry.is_dir() or entry.is_symlink():
        return False
    return all(p.is_file() and (p.name in RUN_FILES or p.suffix == ".mcap") for p in entry.iterdir())


def remove_stale_staging(out_dir: Path) -> list[Path]:
    """Remove what killed runs left: staging in ``out_dir``, replaced previous results and
    temporary folders of older versions beside it; returns the folders removed.

    A folder of previous results being moved (``_keep_prefix``) is never removed: after a
    SIGKILL in the middle of the swap it holds the only copy of the previous results."""
    out_dir = Path(out_dir)
    candidates = [p for p in out_dir.iterdir() if _is_stale(p, (STAGING_PREFIX,))] if out_dir.is_dir() else []
    if out_dir.parent.is_dir():
        candidates += [p for p in out_dir.parent.iterdir()
                       if _is_stale(p, (_trash_prefix(out_dir),)) or _is_legacy_temporary(p, out_dir.name)]
    for entry in candidates:
        shutil.rmtree(entry, ignore_errors=True)
    return candidates


def _manifest(study: Study, runs: list[VariantRun], study_file: Path | str, files: list[str],
              not_run: list[str]) -> dict:
    return {
        "study": study.name,
        "study_file": str(study_file),
        "study_hash": study.digest(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "package_versions": package_versions(),
        "study_definition": study.model_dump(mode="json"),
        "model_info": model_info(study.plant),
        "t_d_s": study.trajectory.duration_s,
        "t_stop_s": study.simulation.t_stop_s,
        "files": files,
        "interrupted": bool(not_run),
        "not_run": not_run,
        "variants": {
            r.name: {"status": r.status, "error": r.error, "failed_at_s": r.failed_at_s,
                     "label": r.spec.label, "kind": r.spec.kind, "reproduction": r.spec.reproduction,
                     "build_time_s": r.build_time_s,
                     "solver": r.stats.as_dict() if r.stats else None}
            for r in runs
        },
    }


def _write_files(study: Study, runs: list[VariantRun], folder: Path, study_file: Path | str,
                 not_run: list[str]) -> list[str]:
    """Write every result file of ``runs`` into ``folder``; returns their names (manifest last)."""
    ok = [r for r in runs if r.status == "ok"]
    timeseries = pd.concat([r.timeseries for r in ok], ignore_index=True)
    metrics = study_metrics(timeseries, study)
    comparisons = compare(metrics, [(c.better, c.baseline) for c in study.comparisons])
    paper = paper_comparison(metrics)
    _write_parquet(timeseries, folder / "timeseries.parquet", "one row per output sample and variant; SI units",
                   units=True)
    _write_parquet(metrics, folder / "metrics.parquet", "SPEC 6 metrics; value in the unit column (SI)")
    _write_parquet(comparisons, folder / "comparisons.parquet", "reduction % = (baseline - better) / baseline * 100")
    _write_parquet(paper, folder / "paper_comparison.parquet", "paper (SPEC 7) versus ours")
    derived = study.plant.derived()
    for r in ok:
        write_mcap(folder / f"{r.name}.mcap", r.timeseries, derived)
    files = run_file_names([r.name for r in ok])
    manifest = _manifest(study, runs, study_file, files, not_run)
    (folder / RUN_FILES[-1]).write_text(json.dumps(manifest, indent=2))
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
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(out_dir)
        staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out_dir))
    except OSError as exc:
        raise _write_error(out_dir, exc) from None
    try:
        files = _write_files(study, runs, staging, study_file, not_run or [])
        with _signals_held():
            _swap_in(staging, out_dir, files)
    except OSError as exc:
        raise _write_error(out_dir, exc) from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir


def _write_error(out_dir: Path, exc: OSError) -> OutputError:
    where = exc.filename or out_dir
    return OutputError(f"{where}: could not write results ({exc.strerror or exc}); the previous results in "
                       f"{out_dir} are as they were. Fix: free disk space or make {out_dir} writable, or choose "
                       "another --out", bad_input=False)


def _swap_in(staging: Path, out_dir: Path, files: list[str]) -> None:
    """Move the previous run's files to ``<name>.previous`` and the new ones from ``staging`` into ``out_dir``."""
    _check_not_users(out_dir, files)
    old = sorted(n for n in owned_files(out_dir) if (out_dir / n).is_file() and not (out_dir / n).is_symlink())
    if old:
        parent = out_dir.parent
        keep = Path(tempfile.mkdtemp(prefix=f"{_keep_prefix(out_dir)}{os.getpid()}-", dir=parent))
        for name in sorted(old, key=lambda n: n == RUN_FILES[-1]):  # the manifest last
            os.replace(out_dir / name, keep / name)
        previous = parent / (out_dir.name + PREVIOUS_SUFFIX)
        if previous.is_dir() and not previous.is_symlink():
            trash = Path(tempfile.mkdtemp(prefix=f"{_trash_prefix(out_dir)}{os.getpid()}-", dir=parent))
            os.replace(previous, trash / previous.name)
            os.replace(keep, previous)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(keep, previous)
    for name in files:
        os.replace(staging / name, out_dir / name)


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
OUTPUT_ENTRIES = {"figures": "folder", "report.html": "file", "report.md": "file", "comparison.md": "file"}


def check_output_entries(directory: Path) -> None:
    """The names compare/plot/report write must not be taken by something of another type."""
    for name, kind in OUTPUT_ENTRIES.items():
        path = directory / name
        if not os.path.lexists(path):
            continue
        if (kind == "folder" and not path.is_dir()) or (kind == "file" and not path.is_file()):
            raise ResultsError(f"{path}: must be a {kind} (compare, plot and report write it), but is not. "
                               "Fix: move or rename it")


def load_results(results_dir: Path | str, tables=tuple(TABLE_FILES)) -> Results:
    """Read the manifest and the given tables of ``results_dir``; ResultsError names what is wrong."""
    directory = Path(results_dir)
    if not directory.is_dir():
        raise ResultsError(f"{directory}: no such results directory; {FIX} "
                           "(results land in results/<study>/)")
    results = Results(directory=directory, manifest=_read_manifest(directory))
    check_output_entries(directory)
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
