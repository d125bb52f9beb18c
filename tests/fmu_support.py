"""Shared helpers of the FMU tests: the FMUs are built once per test session (gcc in the test run)."""

from __future__ import annotations

import functools
import multiprocessing
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from pm3rrr.fmu.build import build_fmu, build_study, compile_binary, definition_factories
from pm3rrr.fmu.codegen import GLUE_SOURCES
from pm3rrr.fmu.cosim import Fmu
from pm3rrr.study.definitions.study import load_study

ROOT = Path(__file__).resolve().parents[1]
STUDY_FILE = ROOT / "configs" / "paper.yaml"
#: sp: an observer-based controller that builds in seconds; im (~160k lines of model code, ~670k with its
#: directional derivatives) is checked by `pm3rrr fmu check` and the engine tests, not built here
TEST_VARIANT = "sp"


@functools.cache
def study():
    return load_study(STUDY_FILE)


@functools.cache
def fmu_dir() -> Path:
    """plant.fmu and sp.fmu of the paper study, built once into a temporary directory."""
    out = Path(tempfile.mkdtemp(prefix="pm3rrr_test_fmu_"))
    build_study(study(), out, [TEST_VARIANT], closed_loop=False)
    return out


def fmu(name: str) -> Fmu:
    return Fmu.open(fmu_dir() / f"{name}.fmu")


class LogCapture:
    """An fmpy logger that keeps the messages (decoded)."""

    def __init__(self):
        self.messages: list[str] = []

    def __call__(self, env, instance, status, category, message):
        self.messages.append(message.decode() if isinstance(message, bytes) else str(message))

    def text(self) -> str:
        return "\n".join(self.messages)


SMALL_VARIANTS = ("bs", "sp")


@functools.cache
def short_study():
    """The paper study up to the end of the move (t_stop = t_d = 0.06 s), to keep the runs short."""
    s = study()
    return s.model_copy(update={"simulation": s.simulation.model_copy(update={"t_stop_s": s.trajectory.duration_s})})


@functools.cache
def small_fmu_dir() -> Path:
    """bs.fmu, closedloop_bs.fmu and closedloop_sp.fmu of the short study, built once (two at a time),
    and the session's plant.fmu and sp.fmu."""
    out = Path(tempfile.mkdtemp(prefix="pm3rrr_test_small_fmu_"))
    makers = [
        make
        for make in definition_factories(short_study(), list(SMALL_VARIANTS), closed_loop=True)
        if make.func.__name__ != "plant_definition"
        and not (make.func.__name__ == "controller_definition" and make.args[1].name == TEST_VARIANT)
    ]
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork")) as pool:
        list(pool.map(_build, makers, [out] * len(makers)))
    for name in ("plant", TEST_VARIANT):  # the session's: same model (their stop time is the paper's 0.1 s)
        shutil.copy(fmu_dir() / f"{name}.fmu", out / f"{name}.fmu")
    return out


def _build(make, out: Path) -> None:
    build_fmu(make(), out)


def small_fmu(name: str) -> Fmu:
    return Fmu.open(small_fmu_dir() / f"{name}.fmu")


@functools.cache
def monolithic_short(variant: str):
    """The engine's time series of ``variant`` on the short study."""
    from pm3rrr.study.run.engine import run_variant

    run = run_variant(short_study(), short_study().controller(variant))
    assert run.status == "ok", run.error
    return run.timeseries


def rebuild_binary(fmu_path: Path, folder: Path, platform: str = "linux64", **options) -> Path:
    """Unzip ``fmu_path`` into ``folder`` and compile its binary for ``platform`` again from the
    sources inside (``options`` as :func:`~pm3rrr.fmu.build.compile_binary` takes them); returns the folder."""
    import re
    import zipfile

    with zipfile.ZipFile(fmu_path) as zf:
        zf.extractall(folder)
    src = folder / "sources"
    sources = re.findall(r"<SourceFile name=\"([^\"]+)\"", (src / "buildDescription.xml").read_text())
    identifier = Path(fmu_path).stem
    suffix = ".dll" if platform == "win64" else ".so"
    compile_binary(
        src,
        sources,
        [n for n in sources if n not in GLUE_SOURCES],
        folder / "binaries" / platform / f"{identifier}{suffix}",
        folder.parent / f"{folder.name}_objects",
        platform=platform,
        **options,
    )
    return folder
