"""The function cache checks every library it loads, the integrator's included (issue 32): a
truncated integrator crashed every later run with SIGBUS, flipped code bytes with SIGILL, another
library in its place with an internal error, and a cache file that is a symlink to /dev/zero was
read without bound.  Each is now rebuilt, with a warning, and the run completes; the runs go in a
process of their own, so a crash would show as its exit code, not take the test session down."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = [pytest.mark.slow, pytest.mark.gcc]

STUDY = {
    "name": "cache_check",
    "controllers": [{"name": "bs", "kind": "bs"}],
    "trajectory": {"kind": "poly9", "duration_s": 0.06},
    "simulation": {"t_stop_s": 0.06, "output_step_s": 0.001},
}


def _run(tmp_path: Path, cache: Path, out: str) -> subprocess.CompletedProcess:
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump(STUDY))
    command = [str(Path(sys.executable).with_name("pm3rrr")), "run", str(study), "--out", str(tmp_path / out)]
    env = {**os.environ, "PM3RRR_CACHE_DIR": str(cache), "COLUMNS": "200"}
    return subprocess.run([*command, "--no-report", "--compile"], capture_output=True, text=True, env=env)


def _integrator(cache: Path) -> Path:
    (found,) = cache.glob("ivp-*/ivp.so")
    return found


def _flip_code_bytes(path: Path) -> None:
    data = bytearray(path.read_bytes())
    start = data.find(b"\x55\x48\x89\xe5")  # a function prologue, else the middle of the file
    start = start if start > 0 else len(data) // 2
    data[start : start + 16] = b"\x0f\x0b" * 8  # ud2: SIGILL if executed
    path.write_bytes(bytes(data))


def _other_library(path: Path) -> None:
    source = path.with_name("other.c")
    source.write_text("int pm3_something_else(void) { return 1; }\n")
    subprocess.run(["gcc", "-shared", "-fPIC", str(source), "-o", str(path)], check=True)
    source.unlink()


def _dev_zero(path: Path) -> None:
    path.unlink()
    path.symlink_to("/dev/zero")


@pytest.fixture(scope="module")
def warm_cache(tmp_path_factory) -> Path:
    """A cache holding the integrator and bs's compiled loop, copied for each case."""
    folder = tmp_path_factory.mktemp("warm")
    result = _run(folder, folder / "cache", "first")
    assert result.returncode == 0, result.stdout + result.stderr
    return folder / "cache"


@pytest.mark.parametrize(
    "damage, target",
    [
        (lambda p: os.truncate(p, 4096), "integrator"),
        (_flip_code_bytes, "integrator"),
        (_other_library, "integrator"),
        (_dev_zero, "integrator"),
        (_dev_zero, "integrator manifest"),
        (_dev_zero, "loop manifest"),
    ],
    ids=["truncated", "flipped-code", "another-library", "symlink-dev-zero", "manifest-dev-zero", "loop-dev-zero"],
)
def test_a_damaged_cache_entry_is_rebuilt_and_the_run_completes(tmp_path, warm_cache, damage, target):
    import shutil

    cache = tmp_path / "cache"
    shutil.copytree(warm_cache, cache, symlinks=True)
    if target == "integrator":
        damage(_integrator(cache))
    elif target == "integrator manifest":
        damage(_integrator(cache).with_name("manifest.json"))
    else:
        (manifest,) = [p for p in cache.glob("*/manifest.json") if "compiled" in p.read_text()]
        damage(manifest)
    result = _run(tmp_path, cache, "damaged")
    output = result.stdout + result.stderr
    assert result.returncode == 0, output  # before: 135 (SIGBUS), 132 (SIGILL), 1 (internal error), MemoryError
    assert "internal error" not in output and "Traceback" not in output
    if target.startswith("integrator"):
        assert "the compiled integrator" in output and "is built again" in output, output
    assert (tmp_path / "damaged" / "metrics.parquet").exists()
    again = _run(tmp_path, cache, "again")  # healed: no warning the second time
    assert again.returncode == 0 and "built again" not in again.stdout + again.stderr
    assert "passed over" not in again.stdout + again.stderr
    assert not _integrator(cache).is_symlink()
