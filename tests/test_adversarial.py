"""Adversarial suite for issue 10: one test per item, each asserting the exit code, a message that
names the field or the limit, and (where a previous result exists) that it is byte-identical afterwards.

Most cases fail before solving; the few that need a solve use a 6 ms horizon with `bs` only.
"""

from __future__ import annotations

import copy
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from synthetic_results import write_synthetic_results
from typer.testing import CliRunner

from pm3rrr.cli import common
from pm3rrr.cli.main import app
from pm3rrr.study.definitions.pathcheck import _condition_peak
from pm3rrr.study.definitions.study import StudyError, load_study
from pm3rrr.study.definitions.studyfile import MAX_STUDY_FILE_BYTES
from pm3rrr.study.model.kinematics import Kinematics
from pm3rrr.study.output import execution, outdir, read
from pm3rrr.study.output import write as results
from pm3rrr.study.output.outdir import OutputError, check_output_dir, remove_stale_staging
from pm3rrr.study.output.write import write_results
from pm3rrr.study.run import batch
from pm3rrr.study.systems.solver import SolverFailure, SolverLimits, integrate

runner = CliRunner()
PAPER = yaml.safe_load(open("configs/paper.yaml"))


def _short_data(**extra) -> dict:
    data = copy.deepcopy(PAPER)
    data["name"] = "short"
    data["trajectory"].update(displacement=[0.005, 0.0, 0.0], duration_s=0.005)
    data["simulation"].update(t_stop_s=0.006)
    data["controllers"] = [c for c in data["controllers"] if c["name"] == "bs"]
    data["comparisons"] = []
    data.update(extra)
    return data


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def _invoke(*args: str):
    result = runner.invoke(app, [str(a) for a in args])
    return result, " ".join(result.output.split())


def _snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` (relative path -> bytes); byte-identical means equal snapshots."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """A short bs-only study, its runs (one solve) and a results folder written from them."""
    base = tmp_path_factory.mktemp("short")
    path = _write(base / "short.yaml", _short_data())
    study = load_study(path)
    runs = batch.run_study(study)
    assert [r.status for r in runs] == ["ok"]
    baseline = write_results(study, runs, base / "baseline", path)
    return {"path": path, "study": study, "runs": runs, "baseline": baseline}


@pytest.fixture
def previous(short, tmp_path):
    """A copy of the baseline results in tmp_path/r and its snapshot."""
    out = tmp_path / "r"
    shutil.copytree(short["baseline"], out)
    return out, _snapshot(out)


# --- data lost -----------------------------------------------------------------


def test_01_all_variants_failing_leaves_the_previous_results(previous, tmp_path):
    out, before = previous
    study = _write(tmp_path / "fail.yaml", _short_data(limits={"max_solver_steps": 3}))
    for _ in range(2):  # a second failing run used to delete the previous results
        result, message = _invoke("run", study, "--out", out, "--no-report")
        assert result.exit_code == 1, message
        assert "no variant succeeded" in message and "limits.max_solver_steps" in message
    assert _snapshot(out) == before
    assert not (tmp_path / "r.previous").exists()


def test_02_user_files_with_run_file_names_are_never_moved(short, previous, tmp_path):
    out, before = previous
    (out / "notes.mcap").write_bytes(b"my notes")
    (out / "mine.txt").write_text("keep me")
    os.mkfifo(out / "pipe")
    for _ in range(2):  # used to go to .previous and be deleted by the next run
        write_results(short["study"], short["runs"], out, short["path"])
    assert (out / "notes.mcap").read_bytes() == b"my notes" and (out / "mine.txt").read_text() == "keep me"
    assert (out / "pipe").exists()
    kept = {p.name for p in (tmp_path / "r.previous").iterdir()}
    assert kept == set(json.loads((out / "manifest.json").read_text())["files"])
    # a file of the user's that has a run file's name is refused, before solving
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "metrics.parquet").write_bytes(b"the user's own table")
    result, message = _invoke("run", short["path"], "--out", fresh)
    assert result.exit_code == 2
    assert f"{fresh / 'metrics.parquet'}" in message and "not written by a previous run" in message
    assert (fresh / "metrics.parquet").read_bytes() == b"the user's own table"


@pytest.mark.parametrize(
    "error, code, said",
    [(KeyboardInterrupt, 130, "interrupted before bs_soft"), (RuntimeError, 1, "internal error (RuntimeError")],
)
def test_03_interruption_keeps_the_finished_variants(error, code, said, short, previous, tmp_path, monkeypatch):
    out, before = previous
    data = _short_data()
    data["controllers"].append({"name": "bs_soft", "kind": "bs", "gains": {"c1": 20.0, "c2": 20.0}})
    study = _write(tmp_path / "two.yaml", data)
    real = execution.run_study

    def interrupted_at_second(study_, wanted, progress=None, **kw):
        def progress_(name, event):
            if name == "bs_soft" and event == "start":
                raise error
            if progress:
                progress(name, event)

        return real(study_, wanted, progress_, **kw)

    monkeypatch.setattr(execution, "run_study", interrupted_at_second)
    result, message = _invoke("run", study, "--out", out, "--workers", "1")  # one after the other
    assert result.exit_code == code, message
    assert said in message and (code == 1 or "finished variants were written" in message)
    manifest = json.loads((out / "manifest.json").read_text())
    assert list(manifest["variants"]) == ["bs"] and manifest["interrupted"] and manifest["not_run"] == ["bs_soft"]
    assert _snapshot(tmp_path / "r.previous") == {k: v for k, v in before.items()}


# --- hangs and unbounded work ---------------------------------------------------


def test_04_alias_bomb_is_refused_quickly_with_a_short_message(tmp_path):
    lines = ["name: bomb", 'a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    lines += ["description: *a9"]
    path = tmp_path / "bomb.yaml"
    path.write_text("\n".join(lines) + "\n")
    assert path.stat().st_size < 1024
    result, message = _invoke("run", path, "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert "PM3RRR_MAX_STUDY_VALUES" in message and "aliases" in message and len(message) < 1000
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("change", [{"output_step_s": 1e-8}, {"output_step_s": 1e-12}, {"t_stop_s": 1e6}])
def test_05_output_samples_are_limited_before_solving(change, tmp_path):
    data = copy.deepcopy(PAPER)
    data["simulation"].update(change)
    result, message = _invoke("run", _write(tmp_path / "big.yaml", data), "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert "limits.max_output_samples" in message and "simulation.output_step_s" in message
    assert not (tmp_path / "o").exists()
    data["simulation"] = {**PAPER["simulation"], "output_step_s": 1e-7}
    data["limits"] = {"max_output_samples": 2_000_000}  # the limit is overridable
    assert load_study(_write(tmp_path / "raised.yaml", data)).limits.max_output_samples == 2_000_000


def test_06_huge_gains_stop_at_the_step_limit(previous, tmp_path):
    out, before = previous
    data = _short_data(limits={"max_solver_steps": 200})
    data["controllers"][0]["gains"] = {"c1": 1e9, "c2": 1e9}
    result, message = _invoke("run", _write(tmp_path / "stiff.yaml", data), "--out", out, "--no-report")
    assert result.exit_code == 1
    assert "200 steps reached the limit limits.max_solver_steps = 200" in message
    assert _snapshot(out) == before
    wall = SolverLimits(max_wall_time_s=5.0, wall_time_name="limits.max_wall_time_s").exceeded(10, 6.0)
    assert "limits.max_wall_time_s = 5 s" in wall


def test_06_a_model_error_fails_the_variant_not_the_program():
    def rhs(t, x):
        if t > 0.5:
            raise RuntimeError("Error in Function::call for 'closed_loop'")
        return -x

    with pytest.raises(SolverFailure) as info:
        integrate(rhs, None, np.array([1.0]), 1.0, state_names=("x",))
    assert "raised RuntimeError" in str(info.value) and 0.0 < info.value.t_fail_s <= 0.5  # last accepted step


# --- bad values that pass validation --------------------------------------------

INF_PLACES = {
    "plant": (lambda d: d["plant"].update(youngs_modulus_pa=float("inf")), "plant.youngs_modulus_pa"),
    "record": (lambda d: d["plant"].update(platform_mass_kg={"value": float("inf")}), "plant.platform_mass_kg.value"),
    "gain": (lambda d: d["controllers"][1].update(gains={"c1": float("inf")}), "controllers.1.gains.c1"),
    "mismatch": (
        lambda d: d["controllers"][2].update(model_mismatch={"platform_mass_kg": float("-inf")}),
        "controllers.2.model_mismatch.platform_mass_kg",
    ),
    "atol_scale": (lambda d: d["simulation"].update(atol_scale=float("inf")), "simulation.atol_scale"),
    "t_stop_s": (lambda d: d["simulation"].update(t_stop_s=float("inf")), "simulation.t_stop_s"),
}


@pytest.mark.parametrize("place", sorted(INF_PLACES))
def test_08_infinite_values_are_rejected_with_their_field(place, tmp_path):
    data = copy.deepcopy(PAPER)
    mutate, field = INF_PLACES[place]
    mutate(data)
    result, message = _invoke("run", _write(tmp_path / "inf.yaml", data), "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert f"{field}: " in message and "not a finite number" in message and "Fix" in message


@pytest.mark.parametrize("phi", [-0.9, -1.0])
def test_09_a_singularity_between_samples_is_found_before_solving(phi, tmp_path):
    data = copy.deepcopy(PAPER)
    data["trajectory"]["displacement"] = [0.030, 0.0, phi]
    result, message = _invoke("run", _write(tmp_path / "sing.yaml", data), "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert "trajectory" in message and "crosses a singularity" in message and "Fix" in message
    assert not (tmp_path / "o").exists()


def test_09_the_peak_search_between_samples_finds_the_dense_maximum():
    study = load_study("configs/paper.yaml")
    kin = Kinematics(study.plant.derived())
    traj = study.trajectory.build()
    t_a, t_b = 0.0, study.trajectory.duration_s
    dense = max(kin.condition_number(p) for p in traj.evaluate(np.linspace(t_a, t_b, 401))[:, 0, :])
    peak, t_peak = _condition_peak(kin, traj, t_a, t_b)
    assert peak >= dense * (1 - 1e-6) and t_a <= t_peak <= t_b


def test_10_duplicate_keys_are_rejected(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text("name: first\ndescription: x\nname: second\n")
    result, message = _invoke("run", path)
    assert result.exit_code == 2
    assert "'name' twice" in message and "line 1" in message and "line 3" in message


def test_11_a_move_shorter_than_the_output_step_is_rejected(tmp_path):
    data = copy.deepcopy(PAPER)
    data["trajectory"]["duration_s"] = 1e-9
    result, message = _invoke("run", _write(tmp_path / "blink.yaml", data), "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert "trajectory.duration_s" in message and "output steps" in message


@pytest.mark.parametrize(
    "step, field", [(7e-4, "trajectory.duration_s"), (0.2, "trajectory.duration_s"), (0.003, "simulation.t_stop_s")]
)
def test_12_output_step_must_divide_the_move_and_the_horizon(step, field, tmp_path):
    data = copy.deepcopy(PAPER)
    data["simulation"]["output_step_s"] = step
    if step == 0.003:
        data["simulation"]["t_stop_s"] = 0.1  # 0.06 / 0.003 = 20, 0.1 / 0.003 is not whole
    result, message = _invoke("run", _write(tmp_path / "step.yaml", data), "--out", tmp_path / "o")
    assert result.exit_code == 2
    assert field in message and ("simulation.output_step_s" in message or "output steps" in message)


def test_13_a_variant_given_twice_runs_once(short, tmp_path):
    out = tmp_path / "once"
    result, message = _invoke("run", short["path"], "--out", out, "--variant", "bs", "--variant", "bs", "--no-report")
    assert result.exit_code == 0, message
    manifest = json.loads((out / "manifest.json").read_text())
    assert list(manifest["variants"]) == ["bs"]
    assert read.load_results(out).timeseries.shape[0] == len(short["study"].output_times())


def test_14_long_names_and_huge_files_are_refused_before_solving(short, tmp_path):
    result, message = _invoke("run", _write(tmp_path / "long.yaml", _short_data(name="n" * 250)))
    assert result.exit_code == 2 and "name: String should have at most 64 characters" in message
    result, message = _invoke("run", short["path"], "--out", tmp_path / ("o" * 250))
    assert result.exit_code == 2 and "too long" in message and not (tmp_path / ("o" * 250)).exists()
    huge = tmp_path / "huge.yaml"
    huge.write_text("name: huge\ndescription: " + "x" * (MAX_STUDY_FILE_BYTES + 10) + "\n")
    result, message = _invoke("run", huge)
    assert result.exit_code == 2 and "PM3RRR_MAX_STUDY_FILE_BYTES" in message and str(huge) in message


# --- tracebacks instead of messages ----------------------------------------------


def test_15_binary_latin1_and_folder_study_files(tmp_path):
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\x00\x01\xff\xfe" * 10)
    latin = tmp_path / "latin.yaml"
    latin.write_bytes("name: m\xfcller\n".encode("latin-1"))
    for path in (binary, latin):
        result, message = _invoke("run", path)
        assert result.exit_code == 2 and str(path) in message and "UTF-8" in message, message
    result, message = _invoke("model", "info", tmp_path)
    assert result.exit_code == 2 and "is a folder, not a study file" in message


def test_16_out_a_file_the_working_folder_and_dotdot(short, tmp_path, monkeypatch):
    target = tmp_path / "a_file"
    target.write_text("mine")
    result, message = _invoke("run", short["path"], "--out", target)
    assert result.exit_code == 2 and "exists and is not a folder" in message and target.read_text() == "mine"
    (tmp_path / "X" / "sub").mkdir(parents=True)
    assert check_output_dir(tmp_path / "X" / "sub" / "..", ["bs"]) == (tmp_path / "X").resolve()
    work = tmp_path / "work"
    (work / "data").mkdir(parents=True)
    (work / "data" / "big.bin").write_bytes(b"x" * 1000)
    monkeypatch.chdir(work)
    result, message = _invoke("run", short["path"], "--out", ".", "--no-report")
    assert result.exit_code == 0, message
    assert (work / "manifest.json").is_file() and (work / "data" / "big.bin").read_bytes() == b"x" * 1000
    assert not [p for p in work.iterdir() if p.name.startswith(".")]  # nothing copied, no staging left


def test_17_unwritable_full_fifo_and_killed_runs(short, previous, tmp_path, monkeypatch):
    out, before = previous

    # a full disk while writing: message, exit 1, previous untouched, no staging left
    def full(frame, path, *a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    with monkeypatch.context() as m:
        m.setattr(results, "write_parquet", full)
        result, message = _invoke("run", short["path"], "--out", out, "--no-report")
    assert result.exit_code == 1 and "No space left on device" in message and "previous results" in message
    assert _snapshot(out) == before and not [p for p in out.iterdir() if p.name.startswith(".")]
    # a read-only folder is refused before solving (os.access is what the check asks; tests run as root)
    with monkeypatch.context() as m:
        real_access = os.access
        m.setattr(
            outdir.os,
            "access",
            lambda path, mode: real_access(path, mode) and not (Path(path) == out and mode & os.W_OK),
        )
        result, message = _invoke("run", short["path"], "--out", out)
    assert result.exit_code == 2 and f"{out}: not writable" in message
    # a FIFO with a run file's name is not ours: refused before solving, left alone
    fifo_dir = tmp_path / "fifo"
    fifo_dir.mkdir()
    os.mkfifo(fifo_dir / "timeseries.parquet")
    result, message = _invoke("run", short["path"], "--out", fifo_dir)
    assert result.exit_code == 2 and "timeseries.parquet: not written by a previous run" in message
    # SIGTERM becomes an interrupt, and an interrupt while writing removes the staging folder
    with pytest.raises(KeyboardInterrupt), common.sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)

    def killed(*a, **k):
        raise common.Terminated()

    with monkeypatch.context() as m:
        m.setattr(results, "write_mcaps", killed)
        with pytest.raises(KeyboardInterrupt):
            write_results(short["study"], short["runs"], out)
    assert _snapshot(out) == before and not [p for p in out.iterdir() if p.name.startswith(".")]
    # staging left by a run killed with SIGKILL is removed by the next run
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = out / f"{outdir.STAGING_PREFIX}{dead.pid}-abcd"
    stale.mkdir()
    (stale / "timeseries.parquet").write_bytes(b"half")
    legacy = tmp_path / ".r.ab12cd34"  # the temporary folder of versions before the staging folder
    legacy.mkdir()
    (legacy / "manifest.json").write_text("{}")
    assert sorted(remove_stale_staging(out)) == sorted([stale, legacy])
    assert not stale.exists() and not legacy.exists() and _snapshot(out) == before


DAMAGES = {
    "variant record not an object": (lambda d: _edit_manifest(d, variants={"bs": "x"}), "'variants'"),
    "t_d_s not a number": (lambda d: _edit_manifest(d, t_d_s="abc"), "'t_d_s'"),
    "figures is a file": (lambda d: (d / "figures").write_text("x"), "figures: must be a folder"),
    "report.html is a folder": (lambda d: (d / "report.html").mkdir(), "report.html: must be a file"),
}


def _edit_manifest(directory: Path, **changes) -> None:
    path = directory / "manifest.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_18_hand_damaged_results_folders(damage, short, tmp_path):
    directory = write_synthetic_results(tmp_path / "res")
    mutate, expected = DAMAGES[damage]
    mutate(directory)
    before = _snapshot(directory)
    for command in ("compare", "plot", "report"):
        result, message = _invoke(command, directory)
        assert result.exit_code == 2, (command, message)
        assert expected in message and "Traceback" not in message, (command, message)
    if damage.startswith(("figures", "report")):  # `run` would draw there: refused before solving
        result, message = _invoke("run", short["path"], "--out", directory)
        assert result.exit_code == 2 and expected in message, message
    assert _snapshot(directory) == before


def test_19_messages_name_the_right_field(tmp_path):
    cases = [
        (
            lambda d: d["plant"].update(platform_joint_angles_deg={"value": [float("nan"), 330.0, 90.0]}),
            "plant.platform_joint_angles_deg.value.0: nan is not a finite number",
        ),
        (
            lambda d: d["plant"].update(platform_mass_kg={"value": 0.5, "sorce": "paper"}),
            "plant.platform_mass_kg.sorce: Extra inputs are not permitted",
        ),
        (
            lambda d: d["controllers"][2].update(model_mismatch={"platform_mas_kg": 0.6}),
            "controllers.2.model_mismatch.platform_mas_kg: Extra inputs are not permitted",
        ),
    ]
    for mutate, expected in cases:
        data = copy.deepcopy(PAPER)
        mutate(data)
        result, message = _invoke("run", _write(tmp_path / "m.yaml", data), "--out", tmp_path / "o")
        assert result.exit_code == 2 and expected in message, message
        assert "trajectory" not in message and "(top level)" not in message


def test_internal_errors_are_messages_unless_debug(short, monkeypatch):
    def broken(path):
        raise RuntimeError("boom")

    monkeypatch.setattr(common, "load_study", broken)
    result, message = _invoke("model", "info", short["path"])
    assert result.exit_code == 1 and "internal error (RuntimeError: boom)" in message and "--debug" in message
    assert "Traceback" not in message
    result, message = _invoke("--debug", "model", "info", short["path"])
    assert result.exit_code == 1 and "Traceback" in message
    common.DEBUG["on"] = False


def test_output_error_is_bad_input_or_failure():
    assert OutputError("x").bad_input and not OutputError("x", bad_input=False).bad_input
    with pytest.raises(StudyError):
        load_study("configs")
