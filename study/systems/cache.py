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
import stat
import struct
import tempfile
import warnings
from collections.abc import Callable
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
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
MODEL_PACKAGES = ("systems", "model", "definitions", "control")


def model_sources(study: Path | None = None) -> list[Path]:
    """Every ``*.py`` under :data:`MODEL_PACKAGES` of the ``study`` folder (default: this package's),
    at any depth: the files :func:`source_hash` reads."""
    study = study or Path(__file__).resolve().parents[1]
    return [path for package in MODEL_PACKAGES for path in sorted((study / package).rglob("*.py"))]


@lru_cache(maxsize=1)
def source_hash() -> str:
    """Hash of the model code (:func:`model_sources`: every ``*.py`` under :data:`MODEL_PACKAGES`,
    recursively), the package and CasADi versions."""
    digest = hashlib.sha256()
    study = Path(__file__).resolve().parents[1]
    for path in model_sources(study):
        digest.update(path.relative_to(study).as_posix().encode())
        digest.update(path.read_bytes())
    try:
        version = metadata.version("pm3rrr")
    except metadata.PackageNotFoundError:  # running from a source tree
        version = "source"
    digest.update(f"{version} casadi {metadata.version('casadi')}".encode())
    return digest.hexdigest()[:16]


#: the largest file the cache reads (a compiled loop's library is about 10 MB, a model's serialised
#: functions a few MB): anything larger, or no regular file (a symlink to /dev/zero, a pipe), is refused
MAX_CACHE_FILE_BYTES = 256 * 2**20


def read_cache_file(path: Path, limit: int = MAX_CACHE_FILE_BYTES) -> bytes:
    """The bytes of the cache file ``path``, read within ``limit``; raises OSError for a symlink,
    something that is not a regular file, or a file larger than the limit (the entry then counts as
    damaged and is built again)."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{path}: not a regular file")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise OSError(f"{path}: larger than the cache's limit of {limit} bytes")
    return data


def file_sha(path: Path) -> str:
    """SHA-256 of a cache file (read within :data:`MAX_CACHE_FILE_BYTES`, no symlink)."""
    return hashlib.sha256(read_cache_file(path)).hexdigest()


def read_manifest(entry: Path) -> dict:
    """An entry's ``manifest.json`` (bounded, no symlink); raises OSError or ValueError."""
    manifest = json.loads(read_cache_file(entry / "manifest.json", limit=2**20))
    if not isinstance(manifest, dict):
        raise ValueError(f"{entry / 'manifest.json'}: not a mapping")
    return manifest


class CacheWarning(UserWarning):
    """Something in the function cache was passed over (the CLI prints it as one line)."""


def cache_warning(message: str) -> None:
    warnings.warn(message, CacheWarning, stacklevel=3)


ELF_MAGIC = b"\x7fELF"
_ELF64_HEADER = struct.Struct("<16sHHIQQQIHHHHHH")  # e_ident ... e_shstrndx (64 bytes)
_ELF64_PROGRAM_HEADER = struct.Struct("<IIQQQQQQ")  # p_type, p_flags, p_offset, ..., p_filesz, p_memsz, p_align


def library_problem(path: Path) -> str | None:
    """Why ``path`` is not a whole 64-bit little-endian ELF shared library, or None.

    Checked before the library is mapped: a truncated library whose recorded checksum was made to
    match would otherwise crash the process with SIGBUS when a page past its end is touched.  Every
    program header (the segments the loader maps) and the section header table must lie within the
    file."""
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            head = fh.read(_ELF64_HEADER.size)
            if len(head) < _ELF64_HEADER.size or head[:4] != ELF_MAGIC:
                return "not an ELF file"
            ident, e_type, _, _, _, phoff, shoff, _, _, phentsize, phnum, shentsize, shnum, _ = _ELF64_HEADER.unpack(
                head
            )
            if ident[4] != 2 or ident[5] != 1 or e_type != 3:
                return "not a 64-bit little-endian shared library"
            if phnum == 0 or phentsize < _ELF64_PROGRAM_HEADER.size or phoff + phnum * phentsize > size:
                return "its program headers lie outside the file (truncated)"
            if shoff + shnum * shentsize > size:
                return f"its section headers end past its {size} bytes (truncated)"
            fh.seek(phoff)
            table = fh.read(phnum * phentsize)
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    for k in range(phnum):
        _, _, offset, _, _, filesz, _, _ = _ELF64_PROGRAM_HEADER.unpack_from(table, k * phentsize)
        if offset + filesz > size:
            return f"segment {k} ends at byte {offset + filesz}, past its {size} bytes (truncated)"
    return None


def read_entry(
    entry: Path, check_library: Callable[[Path, dict], str | None] | None = None
) -> dict[str, ca.Function] | None:
    """The functions of a valid entry, or None (missing, partial, corrupt, or not loadable).

    ``manifest["names"]``: serialised functions (``<key>.casadi``); ``manifest["compiled"]``:
    function key -> (C name, shared library).  Beyond the checksums, a shared library is loaded only
    when it is a whole ELF library (:func:`library_problem`) and ``check_library(path, manifest)``
    (the entry's owner: is it this entry's library?) finds nothing wrong; else a :class:`CacheWarning`
    says why and the entry counts as missing."""
    try:
        manifest = read_manifest(entry)
        for name, sha in manifest["files"].items():
            if file_sha(entry / name) != sha:
                return None
        import casadi as ca  # here: the command line reads this module's warning class without a model

        functions = {n: ca.Function.load(str(entry / f"{n}.casadi")) for n in manifest.get("names", {})}
        for n, (c_name, lib) in manifest.get("compiled", {}).items():
            path = entry / lib
            problem = library_problem(path) or (check_library(path, manifest) if check_library else None)
            if problem:
                cache_warning(
                    f"the function cache's compiled library {path} is passed over: {problem}; the runs "
                    f"use the interpreted functions (`pm3rrr compile` builds it again)"
                )
                return None
            functions[n] = ca.external(c_name, str(path))
        return functions
    except (OSError, KeyError, ValueError, RuntimeError, TypeError, AttributeError):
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
            cache_warning(
                f"could not write the function cache {entry} ({exc.strerror or exc}); the model is "
                "built again next time"
            )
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
