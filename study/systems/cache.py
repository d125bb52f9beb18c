"""The function cache: a model's building blocks, built once, kept on disk, never trusted stale.

The expensive part of a model is the symbolic construction of its SX building blocks (the
plant's Lagrangian dynamics, the controllers' slow part with h10, h10', h10'' and the
epsilon^2 coefficients): seconds each.  :func:`cached_parts` keeps them on disk, serialised,
keyed by the builder, its structural arguments and :func:`source_hash` (the model code of
every layer below ``run/``, the package and CasADi versions), so a changed model never loads a
stale entry.  Every file's SHA-256 is recorded in its entry's manifest and checked on load: a
stale, partial or corrupt entry is rebuilt.  :mod:`.compiler` adds compiled libraries to the
entries of systems.

Location: ``$PM3RRR_CACHE_DIR``, else ``$XDG_CACHE_HOME/pm3rrr``, else ``~/.cache/pm3rrr``.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import warnings
from functools import lru_cache
from importlib import metadata
from pathlib import Path

import casadi as ca

def cache_root() -> Path:
    """The cache folder."""
    env = os.environ.get("PM3RRR_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "pm3rrr"


#: the layers whose code makes the cached functions (everything the symbolic builds import):
#: a change anywhere in them, at any depth, gives new cache keys
MODEL_PACKAGES = ("systems", "model", "spec", "control")


@lru_cache(maxsize=1)
def source_hash() -> str:
    """Hash of the model code (every ``*.py`` under :data:`MODEL_PACKAGES`, recursively), the package
    and CasADi versions."""
    digest = hashlib.sha256()
    study = Path(__file__).resolve().parents[1]
    for package in MODEL_PACKAGES:
        for path in sorted((study / package).rglob("*.py")):
            digest.update(path.relative_to(study).as_posix().encode())
            digest.update(path.read_bytes())
    try:
        version = metadata.version("pm3rrr")
    except metadata.PackageNotFoundError:  # running from a source tree
        version = "source"
    digest.update(f"{version} casadi {ca.__version__}".encode())
    return digest.hexdigest()[:16]


def file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_entry(entry: Path) -> dict[str, ca.Function] | None:
    """The functions of a valid entry, or None (missing, partial, corrupt, or not loadable).

    ``manifest["names"]``: serialised functions (``<key>.casadi``); ``manifest["compiled"]``:
    function key -> (C name, shared library)."""
    try:
        manifest = json.loads((entry / "manifest.json").read_text())
        for name, sha in manifest["files"].items():
            if file_sha(entry / name) != sha:
                return None
        functions = {n: ca.Function.load(str(entry / f"{n}.casadi")) for n in manifest.get("names", {})}
        for n, (c_name, lib) in manifest.get("compiled", {}).items():
            functions[n] = ca.external(c_name, str(entry / lib))
        return functions
    except (OSError, KeyError, ValueError, RuntimeError, TypeError):
        return None


def _parts_entry(builder: str, key) -> Path:
    digest = hashlib.sha256(json.dumps([builder, key], sort_keys=True, default=str).encode()).hexdigest()[:16]
    return cache_root() / f"{builder}-{digest}-{source_hash()}"


def has_cached_parts(builder: str, key) -> bool:
    """Whether :func:`cached_parts` would find an entry (its manifest; the files are checked on load)."""
    return (_parts_entry(builder, key) / "manifest.json").exists()


def cached_parts(builder: str, key, build) -> dict[str, ca.Function]:
    """``build()`` (a dict of CasADi functions), from the disk cache when a valid entry exists."""
    entry = _parts_entry(builder, key)
    functions = read_entry(entry)
    if functions is None:
        functions = build()
        try:
            write_entry(entry, functions)
        except OSError as exc:  # a read-only or full cache must not stop a run
            warnings.warn(f"could not write the function cache {entry}: {exc}", stacklevel=2)
    return functions


def write_entry(entry: Path, functions: dict[str, ca.Function]) -> None:
    """Write the entry into a temporary folder, then move it into place in one rename."""
    entry.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{entry.name}.", dir=entry.parent))
    try:
        for name, fn in functions.items():
            fn.save(str(tmp / f"{name}.casadi"))
        files = {p.name: file_sha(p) for p in tmp.iterdir() if p.suffix == ".casadi"}
        manifest = {"names": {n: fn.name() for n, fn in functions.items()}, "files": files}
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
        if entry.exists():
            shutil.rmtree(entry)  # stale or corrupt (a valid entry would have been read)
        tmp.rename(entry)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


