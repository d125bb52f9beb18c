"""Compiled C of a system, and a system's functions loaded with it where the cache has one.

:func:`compile_system` adds a shared library of a closed loop's ``dynamics`` to the system's
entry of the function cache (:mod:`.cache`): the MX graph expanded to one SX function, written
as C in small chunks (:mod:`.ccode`), compiled at -O1 by the system C compiler and used only
after it agreed with the interpreted function.  :func:`load_functions` gives a system's functions
(assembled once per process), with the compiled library in place of the interpreted ones when the
entry has a valid one.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .cache import cache_root, file_sha, read_cache_file, read_entry, read_manifest, source_hash
from .ccode import DEFAULT_CHUNK, function_sources
from .native import CompiledFunction
from .system import System, numeric_initial_state

COMPILER = "gcc"
OPTIMISATION = "-O1"  # as fast as -O2 on these loops (measured), a third less compiler time
#: no fused multiply-add contraction, so compiled code rounds exactly like the interpreter
C_FLAGS = (OPTIMISATION, "-ffp-contract=off", "-fPIC")


class CompileError(RuntimeError):
    """Generating or compiling C failed (the interpreted functions still serve)."""


@dataclass
class LoadedFunctions:
    """A system's functions and where they came from."""

    functions: dict[str, ca.Function]
    origin: str  # "process" (loaded before in this process) | "cache" | "built"
    compiled: bool  # the right-hand side evaluated by a compiled library
    seconds: float  # build or load time
    #: the compiled libraries' functions by key ("dynamics", "update"), for the compiled integrator
    native: dict[str, CompiledFunction] = field(default_factory=dict)


def entry_dir(system: System) -> Path:
    return cache_root() / f"{system.name}-{system.digest()}-{source_hash()}"


_BUILT: dict[Path, dict[str, ca.Function]] = {}  # this process's systems: a sweep builds each once
#: each compiled library loaded once: its functions and their C symbols (for the compiled integrator)
_LIBRARIES: dict[Path, tuple[dict[str, ca.Function], dict[str, CompiledFunction]] | None] = {}
_ABSENT = object()


def load_functions(system: System, compiled: bool = True) -> LoadedFunctions:
    """The system's functions (assembled in this process once); with ``compiled`` and a library made
    by :func:`compile_system`, ``dynamics`` and ``derivative`` evaluate compiled code."""
    entry = entry_dir(system)
    start = time.perf_counter()
    origin = "process" if entry in _BUILT else "built"
    if origin == "built":
        _BUILT[entry] = dict(system.functions)
    functions = dict(_BUILT[entry])
    library = _library(entry) if compiled else None
    native: dict[str, CompiledFunction] = {}
    if library is not None:
        functions.update(library[0])
        native = library[1]
    return LoadedFunctions(functions, origin, library is not None, time.perf_counter() - start, dict(native))


#: the symbol a compiled library carries, and its text: a marker, then the name of the cache entry it
#: was built for (read from the file's bytes: nothing is loaded to check it)
IDENTITY_SYMBOL = "pm3rrr_library_identity"
IDENTITY_MARKER = "pm3rrr-cache-entry:"


def library_identity(path: Path) -> str | None:
    """The entry name compiled into the library at ``path`` (None: it has none)."""
    try:
        data = read_cache_file(path)
    except OSError:
        return None
    start = data.find(IDENTITY_MARKER.encode())
    if start < 0:
        return None
    start += len(IDENTITY_MARKER)
    end = data.find(b"\0", start, start + 512)
    return data[start:end].decode("ascii", "replace") if end > 0 else None


def _belongs_to(entry: Path):
    """A check for :func:`read_entry`: the library and the manifest were made for ``entry`` (a library
    copied in from another system's entry, with its checksum fixed, is refused)."""

    def check(path: Path, manifest: dict) -> str | None:
        if manifest.get("entry") != entry.name:
            return f"its manifest was written for the entry {manifest.get('entry')!r}, not {entry.name!r}"
        identity = library_identity(path)
        if identity != entry.name:
            return f"it was compiled for {identity!r}, not for this entry ({entry.name})"
        return None

    return check


def _library(entry: Path) -> tuple[dict[str, ca.Function], dict[str, CompiledFunction]] | None:
    """The compiled ``dynamics`` of an entry, ``derivative`` (its xdot) and, for a system with memory,
    ``update``, with their C symbols for the compiled integrator; loaded once."""
    loaded = _LIBRARIES.get(entry, _ABSENT)
    if loaded is _ABSENT:
        found = read_entry(entry, _belongs_to(entry)) if (entry / "manifest.json").exists() else None
        dynamics = (found or {}).get("dynamics")
        loaded = None
        if found is not None and dynamics is not None:
            manifest = read_manifest(entry)
            native = {key: CompiledFunction(entry / lib, symbol) for key, (symbol, lib) in manifest["compiled"].items()}
            loaded = ({**found, "derivative": _first_output(dynamics)}, native)
        # one assignment of both: a task thread never sees a half-made entry, nor one half forgotten
        _LIBRARIES[entry] = loaded
    return loaded  # type: ignore[return-value]


def _first_output(fn: ca.Function) -> ca.Function:
    args = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
    return ca.Function(f"{fn.name()}_xdot", args, [fn.call(args)[0]], fn.name_in(), ["xdot"])


def is_compiled(system: System) -> bool:
    """Whether the cache holds a valid compiled library of ``system``."""
    return _library(entry_dir(system)) is not None


def forget_library(entry: Path) -> None:
    """Read ``entry``'s library from disk again at its next use (another process, or a sweep's
    shipment, may have written it since this process looked)."""
    _LIBRARIES.pop(entry, None)


@dataclass
class CompileReport:
    system: str
    c_lines: int
    seconds: float
    already: bool = False


def compiler_available() -> bool:
    """Whether the system C compiler is on PATH."""
    return shutil.which(COMPILER) is not None


def build_library(
    fn: ca.Function,
    folder: Path,
    stem: str,
    units: int | None = None,
    chunk: int = DEFAULT_CHUNK,
    identity: str | None = None,
) -> int:
    """Write ``fn`` (SX) as C in ``units`` translation units (default: one per core), compile them
    side by side and link ``folder/<stem>.so``; returns the lines of C.  ``identity`` (the
    cache entry's name) is compiled in as :data:`IDENTITY_SYMBOL`.  The sources are removed
    afterwards."""
    if not compiler_available():
        raise CompileError(f"no C compiler ({COMPILER}) on PATH; install gcc to compile")
    texts = function_sources(fn, chunk=chunk, files=units or os.cpu_count() or 1)
    if identity is not None:
        texts = [*texts, f"const char {IDENTITY_SYMBOL}[] = {json.dumps(IDENTITY_MARKER + identity)};\n"]
    sources = [folder / f"{stem}_{k}.c" for k in range(len(texts))]
    for path, text in zip(sources, texts):
        path.write_text(text)
    jobs = [
        subprocess.Popen(
            [COMPILER, *C_FLAGS, "-c", str(src), "-o", str(src.with_suffix(".o"))],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for src in sources
    ]
    errors = [err for job in jobs for _, err in [job.communicate()] if job.returncode != 0]
    if not errors:
        link = subprocess.run(
            [
                COMPILER,
                "-shared",
                "-o",
                str(folder / f"{stem}.so"),
                *[str(src.with_suffix(".o")) for src in sources],
                "-lm",
            ],
            capture_output=True,
            text=True,
        )
        errors = [link.stderr] if link.returncode != 0 else []
    for src in sources:
        src.unlink(missing_ok=True)
        src.with_suffix(".o").unlink(missing_ok=True)
    if errors:
        raise CompileError(f"{COMPILER} failed: {errors[0].strip()[:300]}")
    return sum(text.count("\n") for text in texts)


def compile_system(system: System, params, check_state) -> CompileReport:
    """Compile the system's ``dynamics`` (xdot and every output: the solver's right-hand side and
    the sampling; with memory, also ``update``) into its cache entry.

    The library is used only if it agrees with the interpreted function at ``check_state``
    (with ``params``) to 1e-12 relative; the entry appears in one rename."""
    entry = entry_dir(system)
    if is_compiled(system):
        return CompileReport(system.name, 0, 0.0, already=True)
    start = time.perf_counter()
    keys = ("dynamics", "update") if system.n_memory else ("dynamics",)
    # the memory the loop starts with (zeros may be outside a memory's domain: a noise stream's state)
    memory = numeric_initial_state(system, 0.0, params)[1] if system.n_memory else np.zeros(0)
    entry.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}.", dir=entry.parent))
    try:
        lines, compiled = 0, {}
        for key in keys:
            fn = system.functions[key]
            fn = fn if fn.is_a("SXFunction") else fn.expand(fn.name(), {"cse": True})
            lines += build_library(fn, tmp, key, identity=entry.name)
            lib = ca.external(fn.name(), str(tmp / f"{key}.so"))
            args = (
                0.0,
                np.asarray(check_state, float),
                np.zeros(system.n_inputs),
                np.asarray(params, float),
                memory,
            )
            for got, want in zip(lib.call(list(args)), system.functions[key].call(list(args))):
                got, want = np.asarray(got), np.asarray(want)
                if not np.allclose(got, want, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(want).max()))):
                    raise CompileError(f"compiled {system.name} disagrees with the interpreted function")
            compiled[key] = [fn.name(), f"{key}.so"]
        manifest = {
            "compiled": compiled,
            "files": {lib: file_sha(tmp / lib) for _, lib in compiled.values()},
            "entry": entry.name,
            "system": system.name,
            "digest": system.digest(),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        if entry.exists():
            shutil.rmtree(entry)
        tmp.rename(entry)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    forget_library(entry)
    return CompileReport(system.name, lines, time.perf_counter() - start)
