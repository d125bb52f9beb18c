"""`pm3rrr tune`'s failure paths (issue 32): a resumed tuning is the uninterrupted one, whether it
was killed (SIGKILL) or interrupted (Ctrl-C to the whole process group, a trial in flight); a
tuning that cannot evaluate stops after tune.max_failed_trials; seeds beyond what the samplers take
and a --scheduler that is none are refused before anything is written or started."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.sweep import runner as sweep_runner
from pm3rrr.study.sweep.trials import INTERRUPTED, sampler_seed
from pm3rrr.study.sweep.tune import load_tune, run_tune

runner = CliRunner()
pytestmark = [pytest.mark.slow, pytest.mark.dask]


def _study(sampler: str, trials: int, **tune) -> dict:
    return {
        "name": "tune_resume",
        "controllers": [{"name": "bs", "kind": "bs"}],
        "simulation": {"t_stop_s": 0.07},
        "tune": {
            "gains": {"bs": {"c1": {"low": 20.0, "high": 120.0, "scale": "log"}, "c2": {"low": 20.0, "high": 120.0}}},
            "objectives": [{"tracking_mean_translation_m": 1.0, "elastic_mean_translation_m": 1.0}],
            "sampler": sampler,
            "trials": trials,
            "seed": 11,
            **tune,
        },
    }


def _write(tmp_path: Path, data: dict, name: str = "study.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _complete(folder: Path) -> pd.DataFrame:
    """The complete trials in the order they were told, gains and objectives."""
    trials = pd.read_parquet(folder / "trials.parquet")
    done = trials[trials["state"] == "COMPLETE"].sort_values("trial")
    return done[["gain_c1", "gain_c2", "raw_objective_1", "objective_1"]].reset_index(drop=True)


def _states(folder: Path) -> list[str]:
    with sqlite3.connect(folder / "tune.db") as db:
        return [row[0] for row in db.execute("SELECT state FROM trials ORDER BY number")]


def _tune_process(study_file: Path, out: Path) -> subprocess.Popen:
    """`pm3rrr tune` in a session of its own (a signal can go to its whole process group, as Ctrl-C
    at a terminal does), with SIGINT at its default."""
    return subprocess.Popen(
        [str(Path(sys.executable).with_name("pm3rrr")), "tune", str(study_file), "--out", str(out)]
        + ["--workers", "1", "--no-compile"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _wait_for(proc: subprocess.Popen, out: Path, complete: int, running: bool) -> None:
    deadline = time.monotonic() + 120
    while True:
        assert proc.poll() is None, proc.communicate()[0].decode(errors="replace")
        assert time.monotonic() < deadline, "the tuning did not get there in 120 s"
        try:
            states = _states(out)
        except sqlite3.Error:  # not created yet, or locked for a write
            states = []
        if states.count("COMPLETE") >= complete and (not running or "RUNNING" in states):
            return
        time.sleep(0.01)


@pytest.mark.parametrize(
    "sampler, trials, signum, running",
    [("tpe", 14, signal.SIGKILL, True), ("cmaes", 10, signal.SIGINT, True)],
    ids=["tpe-killed", "cmaes-ctrl-c-with-a-trial-in-flight"],
)
def test_a_resumed_tuning_asks_what_the_uninterrupted_one_asks(tmp_path, sampler, trials, signum, running):
    """TPE beyond its 10 random start-up trials, killed; CMA-ES past its first generation, Ctrl-C to
    the process group while a trial runs.  The complete trials of the resumed folder equal those of
    an uninterrupted tuning with the same seed, gain for gain and objective for objective."""
    study_file = _write(tmp_path, _study(sampler, trials))
    whole = tmp_path / "whole"
    assert not run_tune(load_tune(study_file), whole, workers=1, compile_loops=False).interrupted

    cut = tmp_path / "cut"
    proc = _tune_process(study_file, cut)
    _wait_for(proc, cut, complete=5, running=running)
    os.killpg(proc.pid, signum)
    output = proc.communicate(timeout=120)[0].decode(errors="replace")
    states = _states(cut)
    if signum == signal.SIGINT:  # Ctrl-C: exit 130, the trial in flight marked failed, none left running
        assert proc.returncode == 130, output
        assert "RUNNING" not in states and "FAIL" in states, states
        with sqlite3.connect(cut / "tune.db") as db:
            marked = db.execute("SELECT count(*) FROM trial_user_attributes WHERE key = ?", (INTERRUPTED,))
            assert marked.fetchone()[0] == states.count("FAIL")
    assert 5 <= states.count("COMPLETE") < trials

    result = runner.invoke(app, ["tune", str(study_file), "--out", str(cut), "--workers", "1", "--no-compile"])
    assert result.exit_code == 0, result.output
    assert "RUNNING" not in _states(cut) and "FAIL" in _states(cut)  # a killed trial is marked on resume
    pd.testing.assert_frame_equal(_complete(cut), _complete(whole), check_exact=True)


@pytest.mark.filterwarnings("ignore:The value nan is not acceptable")
def test_a_tuning_that_cannot_evaluate_stops_after_max_failed_trials(tmp_path):
    """Every run fails (2 solver steps allowed), so the paper gains' objective, and every trial's, is
    not a number: optuna marks each trial failed.  Before, run_tune asked for ever."""
    data = _study("tpe", 20, max_failed_trials=3)
    data["limits"] = {"max_solver_steps": 2}
    study_file = _write(tmp_path, data)
    out = tmp_path / "out"
    started = time.monotonic()
    result = runner.invoke(app, ["tune", str(study_file), "--out", str(out), "--workers", "1", "--no-compile"])
    text = " ".join(result.output.split())
    assert result.exit_code == 1, result.output
    assert "bs: 3 trials in a row could not be evaluated" in text and "max_solver_steps" in text, text
    assert "tune.max_failed_trials = 3" in text and time.monotonic() - started < 120
    trials = pd.read_parquet(out / "trials.parquet")
    assert list(trials["state"]) == ["FAIL"] * 3


@pytest.mark.parametrize(
    "change, field",
    [({"seed": 2**63}, "tune.seed"), ({"robust": {"samples": 2, "seed": 2**64, "fields": {}}}, "tune.robust.seed")],
)
def test_seeds_beyond_the_samplers_are_refused_before_any_cluster(tmp_path, change, field):
    data = _study("tpe", 3, **change)
    if "robust" in change:
        data["tune"]["robust"]["fields"] = {"plant.platform_mass_kg": {"distribution": "uniform", "spread": 0.1}}
    out = tmp_path / "out"
    started = time.monotonic()
    result = runner.invoke(app, ["tune", str(_write(tmp_path, data)), "--out", str(out), "--no-compile"])
    assert result.exit_code == 2 and field in " ".join(result.output.split()), result.output
    assert not out.exists() and time.monotonic() - started < 10  # no cluster was started


def test_the_sampler_seed_is_within_32_bits_for_every_seed_and_trial():
    seeds = [sampler_seed(s, k) for s in (0, 1, 2**32 - 1, 2**32, 2**63 - 1) for k in (0, 1, 10**6)]
    assert all(0 <= s < 2**32 for s in seeds) and len(set(seeds)) == len(seeds)


@pytest.fixture
def silent_peer():
    """Sends dask's handshake (as a scheduler does first), then nothing."""
    from distributed.protocol import dumps

    frames = dumps({"compression": None, "python": (3, 11, 7), "pickle-protocol": 5})
    body = struct.pack(f"<{len(frames) + 1}Q", len(frames), *map(len, frames)) + b"".join(map(bytes, frames))
    sock = socket.create_server(("127.0.0.1", 0))
    stop, held = threading.Event(), []

    def serve():
        sock.settimeout(0.1)
        while not stop.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                continue
            conn.sendall(struct.pack("<Q", len(body)) + body)
            held.append(conn)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{sock.getsockname()[1]}"
    stop.set()
    thread.join(2)
    for conn in held:
        conn.close()
    sock.close()


def test_a_scheduler_that_is_none_leaves_the_folder_unwritten(tmp_path, silent_peer, monkeypatch):
    """Before, tune wrote manifest.json and an empty tune.db into --out before it found out, and a
    peer that went silent after the handshake gave exit 1 with an empty reason."""
    monkeypatch.setattr(sweep_runner, "CONNECT_TIMEOUT_S", 1.0)
    study_file = _write(tmp_path, _study("tpe", 3))
    idle = socket.create_server(("127.0.0.1", 0))  # accepts, never speaks
    for address, words in (
        (f"tcp://127.0.0.1:{idle.getsockname()[1]}", "sent no dask handshake"),
        (silent_peer, "did not serve as a scheduler (TimeoutError: "),
    ):
        out = tmp_path / "out"
        result = runner.invoke(app, ["tune", str(study_file), "--out", str(out), "--scheduler", address])
        text = " ".join(result.output.split())
        assert result.exit_code == 2 and words in text and "internal error" not in text, result.output
        assert "TimeoutError: )" not in text and not out.exists()
    idle.close()
