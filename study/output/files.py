"""Writing files so that nothing a user had is lost: atomic writes, parquet with units, versions.

Every file pm3rrr writes goes through :func:`atomic_write_bytes` (a temporary file beside the
target, then one rename) or into a staging folder that :mod:`.outdir` swaps in.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
from importlib import metadata
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pm3rrr.study.run import columns as C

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
