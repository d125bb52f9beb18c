"""Build FMUs: write sources and descriptions, compile with the system C compiler, zip.

``build_fmu`` turns one :class:`~pm3rrr.fmu.definition.FmuDefinition` into ``<out>/<id>.fmu``;
``build_study`` builds the plant, one FMU per controller variant of a study and one closed-loop
FMU (plant + controller) per variant.
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import tempfile
import time
import zipfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from pm3rrr.study.definitions.study import Study

from .codegen import GLUE_SOURCES, write_sources
from .definition import FmuDefinition
from .documentation import documentation_html
from .model_description import build_description, cmake_lists, model_description
from .platforms import PLATFORM, FmuBuildError, check_toolchains, toolchain  # noqa: F401  (the build's vocabulary)
from .study_fmus import closedloop_definition, controller_definition, plant_definition

PARALLEL_BUILDS = 2
GLUE_OPT = "-O2"
#: the generated model code: written in small chunks (pm3rrr.study.systems.ccode), so -O2 stays fast
MODEL_OPT = "-O2"
#: compiler processes at once per FMU (each unit needs up to ~0.3 GB at -O2)
COMPILE_JOBS = max(1, os.cpu_count() or 1)
WARNINGS = [
    "-Wall",
    "-Wno-unused-variable",
    "-Wno-unused-parameter",
    "-Wno-unused-function",
    "-Wno-unused-but-set-variable",
]


@dataclass
class BuiltFmu:
    identifier: str
    path: Path
    guid: str
    build_time_s: float
    definition: FmuDefinition | None  # None when built in a worker process


def model_optimisation(requested: str = "auto") -> str:
    """Optimisation flag of the generated model files: ``requested``, or -O2 for 'auto'."""
    return MODEL_OPT if requested == "auto" else requested


def _run(cmd: list[str], what: str) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise FmuBuildError(f"{cmd[0]} failed ({proc.returncode}) on {what}:\n{proc.stderr[-4000:]}")


def _run_parallel(jobs: list[tuple[list[str], str]]) -> None:
    """Run the compiler commands ``jobs``, :data:`COMPILE_JOBS` at a time."""
    failed: list[str] = []
    running: list = []
    queue_ = list(jobs)
    while queue_ or running:
        while queue_ and len(running) < COMPILE_JOBS:
            cmd, what = queue_.pop(0)
            running.append(
                (subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True), cmd, what)
            )
        proc, cmd, what = running.pop(0)
        _, err = proc.communicate()
        if proc.returncode != 0:
            failed.append(f"{cmd[0]} failed ({proc.returncode}) on {what}:\n{err[-4000:]}")
    if failed:
        raise FmuBuildError("\n".join(failed))


def compile_binary(
    src: Path,
    sources: list[str],
    generated: list[str],
    target: Path,
    objects_dir: Path,
    compiler: str = "gcc",
    optimisation: str = "auto",
    platform: str = PLATFORM,
    defines: tuple[str, ...] = (),
) -> None:
    """Compile ``sources`` (the ``generated`` ones at the model optimisation level) into ``target``
    with the toolchain of ``platform`` (``compiler`` is the linux64 one); ``defines``: extra
    ``NAME=VALUE`` macros."""
    chain = toolchain(platform, compiler)
    target.parent.mkdir(parents=True, exist_ok=True)
    objects_dir.mkdir(parents=True, exist_ok=True)
    objects, jobs = [], []
    for name in sources:
        opt = model_optimisation(optimisation) if name in generated else GLUE_OPT
        obj = objects_dir / (Path(name).stem + ".o")
        jobs.append(
            (
                [
                    chain.compiler,
                    "-std=c99",
                    opt,
                    *chain.compile_flags,
                    "-DPM3RRR_EXPORT=",
                    *(f"-D{d}" for d in defines),
                    *WARNINGS,
                    f"-I{src}",
                    "-c",
                    str(src / name),
                    "-o",
                    str(obj),
                ],
                name,
            )
        )
        objects.append(str(obj))
    _run_parallel(jobs)
    _run([chain.compiler, *objects, "-o", str(target), *chain.link_flags], target.name)


def _zip_directory(directory: Path, fmu_path: Path) -> None:
    tmp = fmu_path.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for file in sorted(directory.rglob("*")):
            if file.is_file():
                zf.write(file, file.relative_to(directory).as_posix())
    tmp.replace(fmu_path)  # atomic: a reader never sees a half-written FMU


def build_fmu(
    defn: FmuDefinition,
    out_dir: Path,
    compiler: str = "gcc",
    optimisation: str = "auto",
    platforms: tuple[str, ...] = (PLATFORM,),
) -> BuiltFmu:
    """Generate, compile (a binary per platform of ``platforms``) and package one FMU as
    ``out_dir/<identifier>.fmu``."""
    start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"pm3rrr_fmu_{defn.identifier}_") as tmp:
        package = Path(tmp) / "fmu"  # exactly what goes into the zip
        src = package / "sources"
        sources, guid = write_sources(defn, src)
        (package / "modelDescription.xml").write_text(model_description(defn, guid, sources))
        (src / "buildDescription.xml").write_text(build_description(defn, sources))
        (src / "CMakeLists.txt").write_text(cmake_lists(defn, sources))
        (package / "documentation").mkdir()
        (package / "documentation" / "index.html").write_text(documentation_html(defn, guid))
        generated = [n for n in sources if n not in GLUE_SOURCES]
        for platform in platforms:
            suffix = toolchain(platform, compiler).suffix
            compile_binary(
                src,
                sources,
                generated,
                package / "binaries" / platform / f"{defn.identifier}{suffix}",
                Path(tmp) / "objects" / platform,
                compiler,
                optimisation,
                platform,
            )
        path = out_dir / f"{defn.identifier}.fmu"
        _zip_directory(package, path)
    return BuiltFmu(defn.identifier, path, guid, time.perf_counter() - start, defn)


def definition_factories(
    study: Study, variants: list[str] | None = None, closed_loop: bool = False
) -> list[Callable[[], FmuDefinition]]:
    """Functions that make the plant definition, one per controller variant (default: all), and with
    ``closed_loop`` one closed-loop definition (plant + controller) per variant."""
    wanted = variants if variants is not None else [c.name for c in study.controllers]
    makers: list[Callable[[], FmuDefinition]] = [partial(plant_definition, study)]
    makers += [partial(controller_definition, study, study.controller(n)) for n in wanted]
    if closed_loop:
        makers += [partial(closedloop_definition, study, study.controller(n)) for n in wanted]
    return makers


def study_definitions(
    study: Study, variants: list[str] | None = None, closed_loop: bool = False
) -> list[FmuDefinition]:
    """The definitions of :func:`definition_factories`."""
    return [make() for make in definition_factories(study, variants, closed_loop)]


def unknown_variants(study: Study, variants: list[str] | None) -> list[str]:
    """The names in ``variants`` that are no controller of ``study``."""
    known = {c.name for c in study.controllers}
    return [v for v in variants or [] if v not in known]


def build_study(
    study: Study,
    out_dir: Path,
    variants: list[str] | None = None,
    compiler: str = "gcc",
    optimisation: str = "auto",
    progress=None,
    closed_loop: bool = True,
    platforms: tuple[str, ...] = (PLATFORM,),
) -> list[BuiltFmu]:
    """Build plant.fmu, <variant>.fmu and (``closed_loop``) closedloop_<variant>.fmu into ``out_dir``,
    each with a binary for every platform of ``platforms``."""
    bad = unknown_variants(study, variants)
    if bad:
        raise KeyError(
            f"no controller variant {bad[0]!r} in study {study.name}; known: {[c.name for c in study.controllers]}"
        )
    check_toolchains(platforms, compiler)
    makers = definition_factories(study, variants, closed_loop)
    if PARALLEL_BUILDS < 2 or len(makers) < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [_build_one(make, out_dir, compiler, optimisation, platforms, progress) for make in makers]
    # separate processes (CasADi's model building holds the GIL): one builds its model and C code
    # while another's compiler runs
    with ProcessPoolExecutor(max_workers=PARALLEL_BUILDS, mp_context=multiprocessing.get_context("fork")) as pool:
        futures = [pool.submit(_build_one, make, out_dir, compiler, optimisation, platforms) for make in makers]
        built = []
        for future in futures:
            result = future.result()
            if progress:
                progress(result.identifier, "ok")
            built.append(result)
    return built


def _build_one(
    make: Callable[[], FmuDefinition],
    out_dir: Path,
    compiler: str,
    optimisation: str,
    platforms: tuple[str, ...] = (PLATFORM,),
    progress=None,
) -> BuiltFmu:
    defn = make()
    if progress:
        progress(defn.identifier, "start")
    result = build_fmu(defn, out_dir, compiler, optimisation, platforms)
    if progress:
        progress(defn.identifier, "ok")
    result.definition = None  # CasADi functions stay in the process that built them
    return result


def default_out_dir(study: Study) -> Path:
    return Path("results") / study.name / "fmu"
