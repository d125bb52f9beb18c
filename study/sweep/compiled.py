"""Compiled closed loops on a sweep's workers: shipped from the client, else compiled at first use.

A worker of a remote cluster has a function cache of its own (``PM3RRR_CACHE_DIR`` on its machine),
empty on a fresh machine: left alone it would run every loop interpreted (CasADi's virtual machine
and scipy's Radau, 10-50 times the CPU of the compiled loop).  Two measures, in this order:

* **shipped**: the client compiles the sweep's loops once (``pm3rrr sweep`` does, as ``pm3rrr
  compile``), :func:`loop_entries` reads their cache entries (manifest and libraries, and the compiled
  integrator) as bytes, and :class:`CompiledLoops`, a dask ``WorkerPlugin``, writes them into each
  worker's cache when the worker joins (:func:`install`): only after every file's SHA-256 matched the
  entry's manifest, the libraries are whole ELF shared libraries compiled for that very entry
  (:func:`~pm3rrr.study.systems.compiler.library_identity`) and the entry was built from the worker's
  model code (the source hash in its name); into a temporary folder renamed into place.
* **compiled at first use**: a task whose loop is still not compiled there (another structure than
  the shipped ones, a library the worker's platform refused, a client without gcc) compiles it on the
  worker (:func:`ensure_compiled`), once per cache: a thread lock and a file lock in the cache
  serialise the tasks and processes that share it.  A worker without gcc runs interpreted; its row's
  ``evaluation`` says so and the worker logs why.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import shutil
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from pm3rrr.study.definitions.study import ControllerSpec, Study

LOG = logging.getLogger("pm3rrr.sweep")
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class EntryFiles:
    """A function-cache entry as bytes: its folder name and its files (name -> content)."""

    name: str
    files: dict[str, bytes]

    def size(self) -> int:
        return sum(len(data) for data in self.files.values())


def loop_entries(study: Study, variants: list[str]) -> list[EntryFiles]:
    """The compiled entries this process's cache holds of the variants' closed loops (on ``study``'s
    plant), and the compiled integrator they run with; empty when none is compiled."""
    from pm3rrr.study.control.closedloop import closed_loop_system
    from pm3rrr.study.systems import native
    from pm3rrr.study.systems.compiler import entry_dir, is_compiled

    entries: list[EntryFiles] = []
    for name in dict.fromkeys(variants):
        loop = closed_loop_system(study, study.controller(name))
        if not is_compiled(loop.system):
            continue
        entry = entry_dir(loop.system)
        manifest = (entry / MANIFEST).read_bytes()
        libraries = json.loads(manifest)["files"]
        entries.append(EntryFiles(entry.name, {MANIFEST: manifest, **{n: (entry / n).read_bytes() for n in libraries}}))
    if entries:
        try:
            solver = Path(native.solver_library()._name)  # the one loaded (built here if the cache lacked it)
            files = {name: (solver.parent / name).read_bytes() for name in (MANIFEST, solver.name)}
            entries.append(EntryFiles(solver.parent.name, files))
        except (native.NativeError, OSError) as exc:  # the workers build it (or run Radau) themselves
            LOG.warning("the compiled integrator is not shipped to the workers: %s", exc)
    return entries


@contextmanager
def _entry_lock(root: Path, name: str) -> Iterator[None]:
    """An exclusive lock on the cache entry ``name`` among the processes sharing ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f".{name}.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _problem(folder: Path, final: Path) -> str | None:
    """Why the files in ``folder`` are not a valid entry ``final`` of this machine's cache, or None:
    a compiled loop's or the compiled integrator's (checked as the integrator checks itself)."""
    from pm3rrr.study.systems import native
    from pm3rrr.study.systems.cache import file_sha, library_problem, source_hash
    from pm3rrr.study.systems.compiler import _belongs_to

    try:
        solver = native.solver_path()
        if final.name.startswith("ivp-"):
            if final.name != solver.parent.name:
                return f"it is the integrator of other C sources than this worker's ({solver.parent.name})"
            return native.solver_problem(folder / solver.name)
        if not final.name.endswith(f"-{source_hash()}"):
            return f"it was built from other model code or versions than this worker's (source hash {source_hash()})"
        manifest = json.loads((folder / MANIFEST).read_text())
        check = _belongs_to(final)
        for name, sha in manifest["files"].items():
            if file_sha(folder / name) != sha:
                return f"{name} does not match the checksum in its manifest"
            problem = library_problem(folder / name) or check(folder / name, manifest)
            if problem:
                return f"{name}: {problem}"
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"not a readable entry ({type(exc).__name__}: {exc})"
    return None


def install(entries: list[EntryFiles], root: Path | None = None) -> dict[str, str]:
    """Write each entry into the function cache ``root`` (default: this process's) unless it holds it
    already; returns entry name -> ``installed``, ``present`` or ``refused: <why>``.  Each entry is
    checked (:func:`_problem`) in a temporary folder and appears in one rename."""
    from pm3rrr.study.systems.cache import cache_root
    from pm3rrr.study.systems.compiler import forget_library

    root = root or cache_root()
    done: dict[str, str] = {}
    for entry in entries:
        final = root / entry.name
        if Path(entry.name).name != entry.name or any(Path(n).name != n for n in entry.files):
            done[entry.name] = "refused: not a plain entry name and file names"
            continue
        with _entry_lock(root, entry.name):
            if final.exists() and _problem(final, final) is None:  # shipped before, or compiled there
                done[entry.name] = "present"
                continue
            tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}.", dir=root))
            try:
                for name, data in entry.files.items():
                    (tmp / name).write_bytes(data)
                    if name.endswith(".so"):
                        (tmp / name).chmod(0o755)
                problem = _problem(tmp, final)
                if problem:
                    done[entry.name] = f"refused: {problem}"
                    continue
                if final.exists():
                    shutil.rmtree(final)  # stale or corrupt: not a valid entry (checked above)
                tmp.rename(final)
                done[entry.name] = "installed"
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        forget_library(final)  # this process may have looked for it before
    return done


class CompiledLoops(WorkerPlugin):
    """Writes the client's compiled loops into each worker's function cache, on every worker that is
    up when it is registered and on every worker that joins later (:func:`install`)."""

    def __init__(self, entries: list[EntryFiles]):
        self.entries = entries
        digest = hashlib.sha256("\n".join(sorted(e.name for e in entries)).encode()).hexdigest()[:16]
        self.name = f"pm3rrr-compiled-loops-{digest}"
        self.installed: dict[str, str] = {}

    def setup(self, worker=None) -> None:
        try:
            self.installed = install(self.entries)
        except OSError as exc:  # a read-only or full cache: the tasks compile or run interpreted
            LOG.warning("pm3rrr: the compiled loops could not be written into %s: %s", _cache(), exc)
            return
        for name, what in self.installed.items():
            (LOG.warning if what.startswith("refused") else LOG.info)("pm3rrr: compiled entry %s %s", name, what)


def _cache() -> Path:
    from pm3rrr.study.systems.cache import cache_root

    return cache_root()


def ship(client, entries: list[EntryFiles]) -> str | None:
    """Register :class:`CompiledLoops` with the cluster of ``client`` (the name it has, None: nothing
    to ship).  Registering waits until every current worker has installed the entries."""
    if not entries:
        return None
    plugin = CompiledLoops(entries)
    client.register_plugin(plugin, name=plugin.name)
    return plugin.name


_COMPILE_LOCK = threading.Lock()
_READY: set[Path] = set()  # entries this process found compiled
_GIVEN_UP: dict[Path, str] = {}  # entries this process cannot compile, and why (said once)


def ensure_compiled(study: Study, spec: ControllerSpec) -> None:
    """Compile ``spec``'s closed loop into this machine's cache unless it is there (once per cache:
    the tasks of a process and the processes sharing the cache wait for the first).  Without a
    compiler, or when compiling fails, the loop runs interpreted and the worker logs why once."""
    from pm3rrr.study.control.closedloop import closed_loop_system
    from pm3rrr.study.run.batch import check_state
    from pm3rrr.study.systems.cache import cache_root
    from pm3rrr.study.systems.compiler import (
        CompileError,
        compile_system,
        compiler_available,
        entry_dir,
        forget_library,
        is_compiled,
    )

    loop = closed_loop_system(study, spec)
    entry = entry_dir(loop.system)
    if entry in _READY or entry in _GIVEN_UP:
        return
    if not is_compiled(loop.system):
        if not compiler_available():
            why = "no C compiler (gcc) on PATH"
        else:
            with _COMPILE_LOCK, _entry_lock(cache_root(), entry.name):
                forget_library(entry)  # another process may have compiled it while this one waited
                try:
                    compile_system(loop.system, loop.values, check_state(loop))
                    why = ""
                except (CompileError, OSError) as exc:
                    why = str(exc)
        if why:
            _GIVEN_UP[entry] = why
            LOG.warning(
                "pm3rrr worker %s:%s: %s runs interpreted (%s): 10-50 times the CPU of the compiled loop. "
                "Fix: install gcc on this machine, or give the workers a cache where it is compiled",
                os.uname().nodename,
                os.getpid(),
                loop.system.name,
                why,
            )
            return
    _READY.add(entry)
