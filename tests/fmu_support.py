"""Shared helpers of the FMU tests: the FMUs are built once per test session (gcc in the test run)."""
from __future__ import annotations

import functools
import tempfile
from pathlib import Path

from pm3rrr.fmu.build import build_study
from pm3rrr.fmu.cosim import Fmu
from pm3rrr.study.spec import load_study

ROOT = Path(__file__).resolve().parents[1]
STUDY_FILE = ROOT / "configs" / "paper.yaml"
TEST_VARIANT = "im"  # the largest controller: every term of SPEC 4


@functools.cache
def study():
    return load_study(STUDY_FILE)


@functools.cache
def fmu_dir() -> Path:
    """plant.fmu and im.fmu of the paper study, built once into a temporary directory."""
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
