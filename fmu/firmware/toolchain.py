"""Compiling a firmware module: the host's gcc (the software-in-the-loop library, the benchmark),
the Cortex-M cross-compiler (code size, static RAM, the worst-case stack) and the ARM Linux
cross-compiler (the build qemu-user runs).

Objects are kept in a build folder under the hash of everything that makes them (the compiler, its
flags, the source and the header it includes), so a module compiled once in a session, or by an
earlier ``--verify``, is not compiled again.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

#: what the module must compile without, on every compiler (the issue's list)
STRICT_WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Wconversion", "-Wdouble-promotion", "-pedantic")
#: no fused multiply-add: the module rounds as the engine's compiled board does (ISO C's default too)
EXACT = ("-ffp-contract=off",)
HOST_COMPILER = "gcc"
CORTEX_M_COMPILER = "arm-none-eabi-gcc"
ARM_LINUX_COMPILER = "arm-linux-gnueabihf-gcc"
QEMU_ARM = "qemu-arm"
#: the Cortex-M targets of the issue: a double-precision FPU for double, a single-precision one for float
CORTEX_M_FLAGS = {
    "double": ("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb"),
    "float": ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb"),
}
#: the ARM Linux build for qemu-user: a Cortex-A class core with a VFPv3 double-precision unit
ARM_LINUX_FLAGS = ("-mcpu=cortex-a9", "-mfpu=vfpv3-d16", "-mfloat-abi=hard", "-static")
OPTIMISATION = "-O2"


class ToolchainError(RuntimeError):
    """A compiler is missing or failed."""


def available(tool: str) -> bool:
    return shutil.which(tool) is not None


def missing_reason(*tools: str) -> str | None:
    """Why a step cannot run here (the tools absent from PATH), or None."""
    absent = [t for t in tools if not available(t)]
    if not absent:
        return None
    return f"{', '.join(absent)} not on PATH (Debian: apt-get install {' '.join(_PACKAGES.get(t, t) for t in absent)})"


_PACKAGES = {
    CORTEX_M_COMPILER: "gcc-arm-none-eabi libnewlib-arm-none-eabi",
    ARM_LINUX_COMPILER: "gcc-arm-linux-gnueabihf libc6-dev-armhf-cross",
    QEMU_ARM: "qemu-user",
    HOST_COMPILER: "gcc",
    "valgrind": "valgrind",
}


def _run(cmd: list[str], what: str) -> subprocess.CompletedProcess:
    if not available(cmd[0]):
        raise ToolchainError(f"{what}: {missing_reason(cmd[0])}")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ToolchainError(f"{cmd[0]} failed ({proc.returncode}) on {what}:\n{proc.stderr[-3000:]}")
    return proc


@dataclass(frozen=True)
class CompiledObject:
    path: Path
    warnings: str  # the compiler's diagnostics (empty: none)
    stack_usage: str  # the -fstack-usage report ('' unless asked for)
    callgraph: str  # the -fcallgraph-info report ('' unless asked for)


def compile_object(
    compiler: str, flags: tuple[str, ...], source: Path, build_dir: Path, includes: tuple[Path, ...] = ()
) -> CompiledObject:
    """``source`` compiled by ``compiler`` with ``flags`` (and -I of its folder and those of
    ``includes``) into ``build_dir``, reused when the same compiler, flags, source and ``includes``
    made it before."""
    version = _version(compiler)
    h = hashlib.sha256("\0".join([compiler, version, *flags]).encode())
    for path in (source, *includes):
        h.update(path.read_bytes())
    key = h.hexdigest()[:20]
    build_dir.mkdir(parents=True, exist_ok=True)
    obj = build_dir / f"{source.stem}-{key}.o"
    log, su, ci = obj.with_suffix(".log"), obj.with_suffix(".su"), obj.with_suffix(".ci")
    if not obj.exists():
        tmp = Path(tempfile.mkdtemp(prefix=".compile.", dir=build_dir))
        try:
            target = tmp / f"{source.stem}.o"
            folders = dict.fromkeys([source.parent, *(path.parent for path in includes)])
            cmd = [compiler, *flags, *(f"-I{f}" for f in folders), "-c", str(source), "-o", str(target)]
            proc = _run(cmd, source.name)
            log.write_text(proc.stderr)
            for suffix, kept in ((".su", su), (".ci", ci)):
                report = tmp / f"{source.stem}{suffix}"
                if report.exists():
                    os.replace(report, kept)
            os.replace(target, obj)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def text(path: Path) -> str:
        return path.read_text() if path.exists() else ""

    return CompiledObject(obj, text(log), text(su), text(ci))


def compile_all(jobs: list[tuple[str, tuple[str, ...], Path, Path, tuple[Path, ...]]]) -> list[CompiledObject]:
    """:func:`compile_object` of each (compiler, flags, source, build folder, includes), one per core
    at a time, in the jobs' order."""
    with ThreadPoolExecutor(max_workers=max(1, os.cpu_count() or 1)) as pool:
        return list(pool.map(lambda job: compile_object(*job), jobs))


_VERSIONS: dict[str, str] = {}


def _version(compiler: str) -> str:
    if compiler not in _VERSIONS:
        _VERSIONS[compiler] = _run([compiler, "--version"], "its version").stdout.splitlines()[0]
    return _VERSIONS[compiler]


def compiler_version(compiler: str) -> str:
    """The first line of ``compiler --version``."""
    return _version(compiler)


def link(compiler: str, flags: tuple[str, ...], objects: list[Path], output: Path, libraries=("-lm",)) -> Path:
    """Link ``objects`` into ``output`` (atomically)."""
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(f".{output.name}.{os.getpid()}.tmp")
    _run([compiler, *flags, "-o", str(tmp), *map(str, objects), *libraries], output.name)
    os.replace(tmp, output)
    return output


@dataclass(frozen=True)
class TargetFigures:
    """A module built for a Cortex-M: its sizes in bytes and its worst-case stack."""

    compiler: str
    flags: tuple[str, ...]
    text_bytes: int  # code and constants (flash)
    data_bytes: int  # initialised static data (flash and RAM)
    bss_bytes: int  # zeroed static data (RAM)
    stack_bytes: int  # the deepest path of the module's own frames through its call graph
    state_bytes: int  # sizeof the caller's state struct (the module's only RAM besides the stack)
    frames: dict[str, int]  # each function's frame (-fstack-usage)
    undefined: tuple[str, ...]  # the symbols the module needs from outside (its libm calls)
    warnings: str
    unbounded: list[str]  # functions without a static frame (none: the stack is bounded)

    @property
    def static_ram_bytes(self) -> int:
        """The module's static data (none) and the caller's state struct."""
        return self.data_bytes + self.bss_bytes + self.state_bytes


def cortex_m_figures(prefix: str, real: str, sources: list[Path], build_dir: Path, state_bytes: int) -> TargetFigures:
    """Compile the module's ``sources`` for the Cortex-M of ``real`` and read its size (``size``), its
    call graph with each function's frame (``-fcallgraph-info=su``: the worst-case stack is the
    deepest path from ``step``, ``init`` or ``set_params``) and the symbols it needs (``nm -u``)."""
    flags = (*STRICT_WARNINGS, *EXACT, OPTIMISATION, *CORTEX_M_FLAGS[real], "-fstack-usage", "-fcallgraph-info=su")
    header = tuple(p for p in sources[0].parent.glob("*.h"))
    objects = [compile_object(CORTEX_M_COMPILER, flags, src, build_dir, header) for src in sources]
    text = data = bss = 0
    undefined: set[str] = set()
    graph = CallGraph()
    for obj in objects:
        out = _run(["arm-none-eabi-size", str(obj.path)], obj.path.name).stdout.splitlines()[-1].split()
        text, data, bss = text + int(out[0]), data + int(out[1]), bss + int(out[2])
        nm = _run(["arm-none-eabi-nm", "-u", str(obj.path)], obj.path.name).stdout.split()
        undefined |= {w for w in nm if w != "U"}
        graph.read(obj.callgraph)
    undefined -= {f"{prefix}_{n}" for n in ("default_params", "init", "set_params", "step")}
    entries = [f"{prefix}_{n}" for n in ("step", "init", "set_params")]
    return TargetFigures(
        CORTEX_M_COMPILER,
        flags,
        text,
        data,
        bss,
        max(graph.deepest(e) for e in entries),
        state_bytes,
        graph.frames,
        tuple(sorted(undefined)),
        "".join(o.warnings for o in objects),
        graph.unbounded,
    )


class CallGraph:
    """The functions of a build with their frames and calls, from gcc's ``-fcallgraph-info=su`` files."""

    def __init__(self) -> None:
        self.frames: dict[str, int] = {}
        self.calls: dict[str, set[str]] = {}
        self.unbounded: list[str] = []  # functions whose frame is not static (a VLA, alloca)

    @staticmethod
    def _name(title: str) -> str:
        return title.split(":")[-1].split(".")[0]  # "file.c:name.constprop.0" -> "name"

    def read(self, text: str) -> None:
        for title, label in re.findall(r'node: \{ title: "([^"]+)" label: "([^"]*)"', text):
            name = self._name(title)
            frame = re.search(r"(\d+) bytes \((\w+)", label)
            if frame:
                self.frames[name] = max(self.frames.get(name, 0), int(frame.group(1)))
                if frame.group(2) != "static":
                    self.unbounded.append(name)
            self.calls.setdefault(name, set())
        for source, target in re.findall(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"', text):
            self.calls.setdefault(self._name(source), set()).add(self._name(target))

    def deepest(self, entry: str, path: tuple[str, ...] = ()) -> int:
        """The largest sum of frames along a call path from ``entry`` (a function outside the build,
        e.g. libm's, counts 0); a cycle (recursion) raises."""
        if entry in path:
            raise ToolchainError(f"recursion: {' -> '.join((*path, entry))}")
        below = [self.deepest(callee, (*path, entry)) for callee in self.calls.get(entry, ())]
        return self.frames.get(entry, 0) + max(below, default=0)
