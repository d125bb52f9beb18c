"""Run a study and write its results so that nothing finished is lost (issue 10).

:func:`run_and_write` runs the variants, keeps each finished run as it ends, and
writes the results once: at the end, or, when the run is interrupted
(KeyboardInterrupt, or SIGTERM turned into one by the caller), with the variants
that had finished, provided at least one of them succeeded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pm3rrr.study.definitions.study import Study
from pm3rrr.study.run.batch import run_study
from pm3rrr.study.run.engine import VariantRun

from .write import write_results


@dataclass
class RunOutcome:
    """What a run did: the finished runs, the variants it did not reach, where it wrote (None: nothing)."""

    runs: list[VariantRun] = field(default_factory=list)
    not_run: list[str] = field(default_factory=list)
    interrupted: bool = False
    written: Path | None = None

    @property
    def any_ok(self) -> bool:
        return any(r.status == "ok" for r in self.runs)


def study_order(study: Study, variants: list[str]) -> list[str]:
    """``variants`` once each, in the order of the study's controllers (every table, progress line and
    file lists the variants in that one order, whichever order they were asked for or finished in);
    names the study does not have last (running them raises, naming the known ones)."""
    position = {c.name: k for k, c in enumerate(study.controllers)}
    return sorted(dict.fromkeys(variants), key=lambda name: position.get(name, len(position)))


def run_and_write(
    study: Study,
    variants: list[str],
    out_dir: Path,
    study_file: Path | str = "",
    *,
    progress: Callable[[str, str], None] | None = None,
    on_time: Callable[[str, float], None] | None = None,
    workers: int = 1,
) -> RunOutcome:
    """Run ``variants`` (each once) and write their results to ``out_dir`` if any succeeded.

    ``workers``: processes running variants side by side.  On KeyboardInterrupt the finished variants
    are written (if one succeeded) and the
    outcome says ``interrupted``; an unexpected error is raised again after the finished
    variants are written; errors of writing (OutputError) propagate."""
    wanted = study_order(study, variants)
    outcome = RunOutcome()
    crash: Exception | None = None
    try:
        run_study(study, wanted, progress, on_time=on_time, on_done=outcome.runs.append, workers=workers)
    except KeyboardInterrupt:
        outcome.interrupted = True
    except Exception as exc:  # an unexpected error in one variant: keep the finished ones, then report it
        outcome.interrupted, crash = True, exc
    outcome.runs.sort(key=lambda r: wanted.index(r.name))  # as they finished: in the study's order
    done = {r.name for r in outcome.runs}
    outcome.not_run = [v for v in wanted if v not in done]
    if outcome.any_ok:
        outcome.written = write_results(
            study, outcome.runs, out_dir, study_file, not_run=outcome.not_run if outcome.interrupted else None
        )
    if crash is not None:
        raise crash
    return outcome
