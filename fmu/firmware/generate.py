"""``pm3rrr codegen``'s one library call: write the modules of a study, and check them if asked."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.systems.cache import cache_root

from .export import WrittenModule, write_firmware
from .verify import VariantReport, verify_modules


def build_folder() -> Path:
    """Where the checks keep their compiled objects (in the function cache, under their content's hash)."""
    return cache_root() / "firmware-build"


@dataclass
class Generated:
    modules: list[WrittenModule]
    reports: list[VariantReport] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.reports)


def generate(
    study: Study,
    names: list[str] | None,
    out: Path,
    real: str,
    source: str,
    verify: bool = False,
    say: Callable[[str], None] = print,
) -> Generated:
    """Write the firmware module of each variant of ``names`` (default: all) into ``out/<variant>/``;
    with ``verify``, check them (:func:`~.verify.verify_modules`)."""
    modules = write_firmware(study, names, out, real, source, on_variant=lambda n: say(f"{n}: writing the module"))
    if not verify:
        return Generated(modules)
    return Generated(modules, verify_modules(study, modules, out, source, build_folder(), say))
