"""The platforms an FMU carries binaries for, and how each is compiled (no model code here, so the
command line names them in its options without loading a model)."""

from __future__ import annotations

import shutil
from dataclasses import dataclass

PLATFORM = "linux64"
#: the platforms an FMU can carry a binary for: linux64 with the system compiler, win64 cross-compiled
#: with mingw-w64 (Debian/Ubuntu: apt-get install mingw-w64)
PLATFORMS = ("linux64", "win64")
MINGW_COMPILER = "x86_64-w64-mingw32-gcc"


class FmuBuildError(RuntimeError):
    """The C compiler failed; the message holds its output."""


@dataclass(frozen=True)
class Toolchain:
    """How the binary of one platform is compiled and linked."""

    platform: str  # binaries/<platform>/
    compiler: str
    suffix: str  # of the shared library
    compile_flags: tuple[str, ...]
    link_flags: tuple[str, ...]

    def missing(self) -> str | None:
        """Why this toolchain cannot build here (its compiler is not on PATH), or None."""
        if shutil.which(self.compiler) is not None:
            return None
        if self.platform == "win64":
            return (
                f"the win64 binary is cross-compiled with mingw-w64, but {self.compiler} is not on PATH. Fix: "
                "install it (Debian/Ubuntu: apt-get install mingw-w64), or leave win64 out of --platforms"
            )
        return f"C compiler {self.compiler!r} not found on PATH; install gcc (or pass another compiler)"


def toolchain(platform: str, compiler: str = "gcc") -> Toolchain:
    """The toolchain of ``platform`` (:data:`PLATFORMS`).  Only the FMI functions are exported: the
    model code's ``PM3RRR_EXPORT`` is defined empty (the CMakeLists.txt inside does the same); on
    linux64 everything else has hidden visibility, on win64 the FMI headers mark the FMI functions
    ``__declspec(dllexport)``, which keeps the linker from exporting every other symbol."""
    if platform == "linux64":
        return Toolchain(platform, compiler, ".so", ("-fPIC", "-fvisibility=hidden"), ("-shared", "-lm"))
    if platform == "win64":
        # C99 printf formats (%lld in the log messages) from mingw's stdio; libgcc linked in, so the DLL
        # needs no DLL of the compiler's beside it
        return Toolchain(
            platform, MINGW_COMPILER, ".dll", ("-D__USE_MINGW_ANSI_STDIO=1",), ("-shared", "-static-libgcc")
        )
    raise ValueError(f"unknown platform {platform!r}; known: {', '.join(PLATFORMS)}")


def parse_platforms(text: str) -> tuple[str, ...]:
    """``"linux64,win64"`` -> ("linux64", "win64"); a name outside :data:`PLATFORMS` raises ValueError."""
    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    unknown = [n for n in names if n not in PLATFORMS]
    if unknown or not names:
        raise ValueError(
            f"--platforms {text!r}: {'unknown ' + ', '.join(unknown) if unknown else 'no platform'}. "
            f"Fix: give a comma-separated list of {', '.join(PLATFORMS)}"
        )
    return names


def check_toolchains(platforms: tuple[str, ...], compiler: str = "gcc") -> None:
    """Raise :class:`FmuBuildError` (before any work) when a platform's compiler is missing."""
    for platform in platforms:
        problem = toolchain(platform, compiler).missing()
        if problem:
            raise FmuBuildError(problem)
