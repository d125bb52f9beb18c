"""optuna's side of a tuning (`pm3rrr tune`, :mod:`.tune`): the seeded samplers, asking and marking
trials, the failure streak that stops a tuning, and the trials read back (the best, the table).

Trial k of a variant is sampled with a seed made of ``tune.seed`` and k (:func:`sampler_seed`) from
its complete trials alone, so a tuning resumed after Ctrl-C or a kill asks what an uninterrupted one
asks; the trials in flight at an interruption are marked failed, as :data:`INTERRUPTED`.  Ctrl-C and
SIGTERM wait out optuna's storage writes (:func:`interrupts_deferred`).
"""

from __future__ import annotations

import math
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from pm3rrr.study.definitions.tunespec import TuneSpec


def sampler_seed(seed: int, completed_trials: int) -> int:
    """The seed of a variant's sampler when it holds ``completed_trials`` complete trials: a function of
    ``tune.seed`` and that count alone (numpy's SeedSequence with the count as its spawn key, so no two
    pairs share a seed's words; within the 32 bits optuna's samplers take), so a resumed tuning
    samples what an uninterrupted one samples."""
    return int(np.random.SeedSequence(seed, spawn_key=(completed_trials,)).generate_state(1)[0])


def _sampler(spec: TuneSpec, completed_trials: int):
    """The sampler of the next trial of a variant that holds ``completed_trials`` complete trials."""
    import optuna

    seed = sampler_seed(spec.seed, completed_trials)
    if spec.sampler == "cmaes":
        return _CountedTrials(
            optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False), completed_trials
        )
    return optuna.samplers.TPESampler(seed=seed, multivariate=True)  # reads no trial number


class _CountedTrials:
    """CMA-ES shown the trial it samples under its index among the complete trials.

    optuna's CMA-ES seeds each sample with the trial's number, and a trial interrupted by Ctrl-C or
    a kill keeps its number in tune.db (marked failed): without this, every sample after an
    interruption would differ from an uninterrupted run's.  (TPE reads no number; shown one, its
    multivariate sampling changes, so it is used as it is.)"""

    def __init__(self, inner, index: int) -> None:
        self._inner, self._index = inner, index

    def _shown(self, trial):
        import copy

        shown = copy.copy(trial)
        shown.number = self._index
        return shown

    def infer_relative_search_space(self, study, trial):
        return self._inner.infer_relative_search_space(study, self._shown(trial))

    def sample_relative(self, study, trial, search_space):
        return self._inner.sample_relative(study, self._shown(trial), search_space)

    def sample_independent(self, study, trial, param_name, param_distribution):
        return self._inner.sample_independent(study, self._shown(trial), param_name, param_distribution)

    def before_trial(self, study, trial) -> None:
        self._inner.before_trial(study, trial)

    def after_trial(self, study, trial, state, values) -> None:
        self._inner.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self._inner.reseed_rng()


#: a trial's user attribute: interrupted (Ctrl-C, a kill; failed, and asked again on resume)
INTERRUPTED = "interrupted"


def ask_trial(study, spec: TuneSpec):
    """The next trial of ``study``, sampled by a sampler seeded with ``tune.seed`` and the count of
    complete trials (:func:`sampler_seed`).  The samplers read complete trials only, so after an
    interruption the next trial is the one the interrupted trial was, and every later one follows."""
    study.sampler = _sampler(spec, len(completed(study)))
    return study.ask()


@contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Within the block, Ctrl-C (SIGINT) and SIGTERM wait: raised as KeyboardInterrupt when it ends.

    optuna's SQLite storage turns an interruption inside a write into a StorageInternalError (exit 1,
    an internal error, and a trial left running), so its writes are not interrupted; the block is
    short (an ask, a tell).  Outside the main thread signals cannot be handled: nothing is deferred."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {signum: signal.signal(signum, lambda n, _: received.append(n)) for signum in signals}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if received:
        raise KeyboardInterrupt


def mark_interrupted(study) -> None:
    """Mark every running trial of ``study`` failed, as interrupted (the resumed tuning asks for the
    same gains again).  Only this process writes the folder's tune.db, so a running trial is one it
    had in flight: asked, sampled or evaluated, whichever phase Ctrl-C, SIGTERM or a kill hit."""
    from optuna.trial import TrialState

    storage = study._storage
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        storage.set_trial_user_attr(t._trial_id, INTERRUPTED, True)
        storage.set_trial_state_values(t._trial_id, TrialState.FAIL)


def _unevaluated(trial) -> bool:
    """A finished trial that says nothing of its gains: failed (a NaN objective), or every run failed."""
    from optuna.trial import TrialState

    runs = trial.user_attrs.get("runs", 0)
    return trial.state == TrialState.FAIL or (runs > 0 and trial.user_attrs.get("failed_runs", 0) >= runs)


def failure_streak(study, spec: TuneSpec, variant: str, rows: list[dict]) -> str:
    """Why the tuning stops: the last ``tune.max_failed_trials`` trials of ``variant`` could not be
    evaluated (interrupted trials do not count); '' while they could."""
    finished = [
        t for t in study.get_trials(deepcopy=False) if t.state.is_finished() and not t.user_attrs.get(INTERRUPTED)
    ]
    recent = finished[-spec.max_failed_trials :]
    if len(recent) < spec.max_failed_trials or not all(_unevaluated(t) for t in recent):
        return ""
    reasons = [r.get("reason") for r in rows if r.get("status") != "ok" and r.get("reason")]
    why = f"its last run failed: {reasons[-1]}" if reasons else "its objective is not a finite number"
    return (
        f"{variant}: {len(recent)} trials in a row could not be evaluated ({why}), tune.max_failed_trials = "
        f"{spec.max_failed_trials}"
    )


def completed(study) -> list:
    from optuna.trial import TrialState

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def best_trial(study, spec: TuneSpec, reference: list[float]) -> dict | None:
    """The best feasible complete trial: the lowest objective, or with two objectives the point of
    the Pareto front with the smallest sum of the objectives each divided by its paper-gains value."""
    trials = [
        t for t in completed(study) if t.user_attrs.get("violation", 1.0) <= 0 and not t.user_attrs.get("failed_runs")
    ]
    if not trials:
        return None

    def score(t) -> float:
        return float(sum(v / r if r else v for v, r in zip(t.values, reference)))

    chosen = min(trials, key=score)
    return {"trial": chosen.number, "gains": dict(chosen.params), "objectives": list(chosen.values)}


def trials_table(studies: dict, spec: TuneSpec) -> list[dict]:
    rows = []
    for v, study in studies.items():
        for t in study.get_trials(deepcopy=False):
            row = {
                "variant": v,
                "trial": t.number,
                "state": t.state.name,
                "violation": t.user_attrs.get("violation", math.nan),
                "failed_runs": t.user_attrs.get("failed_runs", 0),
                "runs": t.user_attrs.get("runs", 0),
                "run_cpu_s": t.user_attrs.get("run_cpu_s", 0.0),
            }
            row["feasible"] = bool(row["violation"] == 0 and row["failed_runs"] == 0)
            for k in range(len(spec.objectives)):
                row[f"objective_{k + 1}"] = t.values[k] if t.values else math.nan
                raw = t.user_attrs.get("raw")
                row[f"raw_objective_{k + 1}"] = raw[k] if raw else math.nan
            for g in spec.gains[v]:
                row[f"gain_{g}"] = t.params.get(g, math.nan)
            rows.append(row)
    return rows
