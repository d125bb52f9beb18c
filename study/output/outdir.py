"""The results folder a run writes: what it owns, what it may replace, and the swap.

A run owns only the files it wrote; ``manifest.json`` lists them (``files``).
:func:`check_output_dir` refuses, before solving, a folder the run may not write
(a file, too long a name, not writable, or holding a user's file with a run
file's name).  :func:`swap_in` moves the previous run's files to
``<folder>.previous/`` and the new ones from a staging folder into place.
:func:`remove_stale_staging` clears what killed runs left.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
from contextlib import contextmanager
from pathlib import Path

RUN_FILES = (
    "timeseries.parquet",
    "metrics.parquet",
    "comparisons.parquet",
    "paper_comparison.parquet",
    "foxglove_layout.json",
    "manifest.json",
)
STAGING_PREFIX = ".pm3rrr-staging-"  # + "<pid>-<random>": a run's unfinished writes
PREVIOUS_SUFFIX = ".previous"
NAME_MAX = 255  # bytes in one file name (Linux, macOS)
PATH_MAX = 4000  # bytes in a path, with room for the file names below it
_NAME_ROOM = len(PREVIOUS_SUFFIX) + len(STAGING_PREFIX) + 24  # staging and previous names built from it


class ResultsError(ValueError):
    """A results directory that cannot be read; the message names the file and the fix."""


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
    ok = (
        [v for v, info in variants.items() if isinstance(info, dict) and info.get("status") == "ok"]
        if isinstance(variants, dict)
        else []
    )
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
        raise OutputError(
            f"{out_dir}: the folder name is too long for the file system (at most "
            f"{NAME_MAX - _NAME_ROOM} bytes, path at most {PATH_MAX}). {fix} with a shorter name"
        )
    for target in (_writable_ancestor(out_dir), _writable_ancestor(out_dir.parent)):
        if not os.access(target, os.W_OK | os.X_OK):
            raise OutputError(
                f"{target}: not writable, so results cannot be written to {out_dir}. {fix}, or make {target} writable"
            )
    previous = out_dir.with_name(out_dir.name + PREVIOUS_SUFFIX)
    if os.path.lexists(previous) and (previous.is_symlink() or not previous.is_dir()):
        raise OutputError(
            f"{previous}: exists and is not a folder, so the previous results cannot be kept there. "
            "Fix: move or rename it, or choose another --out"
        )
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
            raise OutputError(
                f"{path}: not written by a previous run (not a file listed in {out_dir / RUN_FILES[-1]})"
                f"; the run does not replace files of yours. Fix: move or rename it, or choose "
                "another --out"
            )


OUTPUT_ENTRIES = {"figures": "folder", "report.html": "file", "report.md": "file", "comparison.md": "file"}


def check_output_entries(directory: Path) -> None:
    """The names compare/plot/report write must not be taken by something of another type."""
    for name, kind in OUTPUT_ENTRIES.items():
        path = directory / name
        if not os.path.lexists(path):
            continue
        if path.is_symlink():  # writing through it would replace the files of its target
            raise OutputError(
                f"{path}: is a symbolic link (to {os.readlink(path)}); compare, plot and report write "
                f"into it and would overwrite what its target holds. Fix: replace it by a real {kind} "
                "or remove the link"
            )
        if (kind == "folder" and not path.is_dir()) or (kind == "file" and not path.is_file()):
            raise OutputError(
                f"{path}: must be a {kind} (compare, plot and report write it), but is not. Fix: move or rename it"
            )


@contextmanager
def signals_held():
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
            pid = entry.name[len(prefix) :].split("-", 1)[0]
            return pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid))
    return False


def _is_legacy_temporary(entry: Path, name: str) -> bool:
    """``.<name>.XXXXXXXX`` of versions before the staging folder, holding only run files."""
    tail = entry.name[len(name) + 2 :]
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
        candidates += [
            p
            for p in out_dir.parent.iterdir()
            if _is_stale(p, (_trash_prefix(out_dir),)) or _is_legacy_temporary(p, out_dir.name)
        ]
    for entry in candidates:
        shutil.rmtree(entry, ignore_errors=True)
    return candidates


def write_error(out_dir: Path, exc: OSError) -> OutputError:
    """The message for a failure while writing (full disk, permissions changed): exit 1, nothing lost."""
    where = exc.filename or out_dir
    return OutputError(
        f"{where}: could not write results ({exc.strerror or exc}); the previous results in "
        f"{out_dir} are as they were. Fix: free disk space or make {out_dir} writable, or choose "
        "another --out",
        bad_input=False,
    )


def new_staging(out_dir: Path) -> Path:
    """Create ``out_dir`` if needed, clear what killed runs left, and return a fresh staging folder in it."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(out_dir)
        return Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out_dir))
    except OSError as exc:
        raise write_error(out_dir, exc) from None


def swap_in(staging: Path, out_dir: Path, files: list[str]) -> None:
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
