"""The win64 binary of the FMUs (issue 23, item 10): cross-compiled with mingw-w64, only the FMI
functions exported, and under wine the same outputs as the linux64 binary.

A small FMI master (tests/data/fmi_master.c) is compiled twice from one source, natively and with
mingw-w64; each runs the plant open loop (piecewise-constant torques) and a closed-loop FMU for
0.1 s at communication steps of 1 ms, printing 17 digits.  The binaries differ only in the C
library's sin, cos, acos and atan2 (glibc against wine's msvcrt: an ulp here and there), so the
first step already differs in the last bits.  The large outputs (platform position [m], motor angle
[rad]) agree to 1e-12 of their largest magnitude; the small ones (the gauge curvature, the rotation
phi, the elastic displacement, the tracking error) are small differences of large terms, where an
ulp of those terms is about 1e-13 of their unit and so 1e-11 of the signal: they agree to 1e-9 of
their scale (measured: plant 3.5e-11, closedloop_bs 8.9e-11; a Newton tolerance of 1e-15 instead
of 1e-10 in the glue changes nothing, so it is round-off, not the solver).
Needs x86_64-w64-mingw32-gcc and wine (Debian: apt-get install mingw-w64 wine; .ci/run installs them
where apt-get can); without them the test is skipped and says so."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmu_support import rebuild_binary, small_fmu_dir, study

from pm3rrr.fmu.build import build_fmu
from pm3rrr.fmu.platforms import MINGW_COMPILER, toolchain

MASTER = Path(__file__).parent / "data" / "fmi_master.c"
WINE = shutil.which("wine") or shutil.which("wine64") or "wine"  # the skip below says when neither is there
OBJDUMP = shutil.which("x86_64-w64-mingw32-objdump") or "x86_64-w64-mingw32-objdump"
pytestmark = [
    pytest.mark.slow,
    pytest.mark.fmu,
    pytest.mark.gcc,
    pytest.mark.skipif(
        not (shutil.which(MINGW_COMPILER) and shutil.which(WINE) and shutil.which(OBJDUMP)),
        reason="win64 FMUs need mingw-w64 (x86_64-w64-mingw32-gcc, -objdump) and wine to cross-build and run them; "
        "install them with `apt-get install mingw-w64 wine` (.ci/run does where apt-get works)",
    ),
]
STEP_S, STEPS = 1e-3, 100  # 0.1 s
TORQUES = "1.5,-1,0.5;-0.5,1,0.8;0.2,0.3,-1"  # N m, each row held for 30 steps
REL_TOL = 1e-12  # of the largest magnitude of a large output (position, motor angle)
SMALL_REL_TOL = 1e-9  # of a small output's largest magnitude (see above)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("win64")


@pytest.fixture(scope="module")
def plant_dir(work) -> Path:
    """plant.fmu built with both binaries (the path of `pm3rrr fmu build --platforms linux64,win64`), unzipped."""
    from pm3rrr.fmu.study_fmus import plant_definition

    built = build_fmu(plant_definition(study()), work / "fmu", platforms=("linux64", "win64"))
    return _unzip(built.path, work / "plant")


@pytest.fixture(scope="module")
def closedloop_dir(work) -> Path:
    """closedloop_bs.fmu of the test session (linux64), its win64 binary cross-compiled from the
    sources inside with the toolchain the build uses."""
    return rebuild_binary(small_fmu_dir() / "closedloop_bs.fmu", work / "closedloop_bs", platform="win64")


@pytest.fixture(scope="module")
def masters(work, plant_dir) -> tuple[Path, Path]:
    """The master compiled natively and for win64 (FMI headers from the FMU's sources)."""
    include = f"-I{plant_dir / 'sources'}"
    native, windows = work / "fmi_master", work / "fmi_master.exe"
    subprocess.run(
        ["gcc", "-std=c99", "-O2", "-D_POSIX_C_SOURCE=200112L", include, str(MASTER), "-o", str(native), "-ldl"],
        check=True,
    )
    subprocess.run(
        [
            MINGW_COMPILER,
            "-std=c99",
            "-O2",
            *toolchain("win64").compile_flags,
            include,
            str(MASTER),
            "-o",
            str(windows),
        ],
        check=True,
    )
    return native, windows


def _unzip(fmu: Path, folder: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(folder)
    return folder


def _description(folder: Path) -> tuple[str, dict[str, int]]:
    text = (folder / "modelDescription.xml").read_text()
    found = re.search(r'guid="([^"]+)"', text)
    assert found is not None, folder
    guid = found.group(1)
    refs = {name: int(vr) for name, vr in re.findall(r'name="([^"]+)" valueReference="(\d+)"', text)}
    return guid, refs


def _wine_env(work: Path) -> dict[str, str]:
    # a prefix of the test's own; no Mono or Gecko (wine would offer to download them)
    return {
        **os.environ,
        "WINEPREFIX": str(work / "wineprefix"),
        "WINEDEBUG": "-all",
        "WINEDLLOVERRIDES": "mscoree,mshtml=",
    }


def _run(command: list[str], env=None) -> np.ndarray:
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return np.loadtxt(done.stdout.replace("\r", "").splitlines())


def _compare(folder: Path, identifier: str, outputs: dict[str, float], masters, work, inputs=()) -> dict:
    """Run ``identifier`` natively and under wine; check each output's largest difference against its
    tolerance (relative to its largest magnitude); returns the measured relative differences."""
    guid, refs = _description(folder)
    names = list(outputs)
    args = [guid, repr(STEP_S), str(STEPS), ",".join(str(refs[n]) for n in names)]
    if inputs:
        args += [",".join(str(refs[n]) for n in inputs), TORQUES, "30"]
    native = _run([str(masters[0]), str(folder / "binaries" / "linux64" / f"{identifier}.so"), *args])
    dll = "Z:" + str(folder / "binaries" / "win64" / f"{identifier}.dll").replace("/", "\\")
    windows = _run([WINE, str(masters[1]), dll, *args], env=_wine_env(work))
    assert native.shape == windows.shape == (STEPS + 1, 1 + len(names))
    np.testing.assert_array_equal(native[:, 0], windows[:, 0])
    assert np.ptp(native[:, 1:], axis=0).min() > 0  # every output moves: the comparison means something
    scale = np.abs(native[:, 1:]).max(axis=0)
    measured = dict(zip(names, (np.abs(native[:, 1:] - windows[:, 1:]) / scale).max(axis=0).tolist()))
    for name, tol in outputs.items():
        assert measured[name] <= tol, (
            f"{identifier}: {name} on win64 differs from linux64 by {measured[name]:.3g} of its scale"
        )
    return measured


def _exports(dll: Path) -> list[str]:
    dump = subprocess.run([OBJDUMP, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    table = dump.split("[Ordinal/Name Pointer] Table", 1)[1].split("\n\n", 1)[0]
    return sorted(line.split()[-1] for line in table.strip().splitlines())


def test_every_binary_exports_only_the_fmi_functions(plant_dir, closedloop_dir):
    names = zipfile.ZipFile(plant_dir.parent / "fmu" / "plant.fmu").namelist()
    assert "binaries/win64/plant.dll" in names and "binaries/linux64/plant.so" in names
    for folder, identifier in ((plant_dir, "plant"), (closedloop_dir, "closedloop_bs")):
        exported = _exports(folder / "binaries" / "win64" / f"{identifier}.dll")
        assert len(exported) == 44 and all(n.startswith("fmi2") for n in exported), exported
        nm = subprocess.run(
            ["nm", "-D", "--defined-only", str(folder / "binaries" / "linux64" / f"{identifier}.so")],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert sorted(line.split()[-1] for line in nm.splitlines()) == exported
    cmake = (plant_dir / "sources" / "CMakeLists.txt").read_text()
    assert "PM3RRR_EXPORT=" in cmake  # a rebuild from the sources hides the model code the same way


def test_the_win64_plant_and_closed_loop_under_wine_equal_linux64(plant_dir, closedloop_dir, masters, work):
    large, small = REL_TOL, SMALL_REL_TOL
    plant = _compare(
        plant_dir,
        "plant",
        {"pose_x": large, "pose_y": large, "theta[1]": large, "pose_phi": small, "m[2]": small},
        masters,
        work,
        inputs=["tau[1]", "tau[2]", "tau[3]"],
    )
    loop = _compare(
        closedloop_dir,
        "closedloop_bs",
        {
            "plant.pose_x": large,
            "plant.pose_y": large,
            "plant.pose_phi": small,
            "plant.elastic_x": small,
            "tracking.error_y": small,
        },
        masters,
        work,
    )
    print(
        "win64 under wine against linux64, largest difference / output scale:",
        {
            k: f"{v:.2g}"
            for k, v in {
                **{f"plant {n}": v for n, v in plant.items()},
                **{f"closedloop_bs {n}": v for n, v in loop.items()},
            }.items()
        },
    )
