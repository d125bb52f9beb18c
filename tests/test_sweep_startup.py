"""The start of a sweep under attack (issue 23, items 1 and 4).

`pm3rrr sweep --scheduler` at something that is not a dask scheduler (an HTTP server, a service
answering garbage, ucx://) fails within the connect timeout with a message naming the address and
the fix, and leaves nothing in the sweep folder; a local cluster that fails to start is a message
with exit code 1; Ctrl-C or SIGTERM while it starts exits 130 with the manifest written and no
traceback (of this process or of its workers)."""

import copy
import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from pm3rrr.cli.main import app
from pm3rrr.study.sweep import runner as sweeprun
from pm3rrr.study.sweep.plan import load_sweep
from pm3rrr.study.sweep.runner import SweepError, probe_scheduler, run_sweep, scheduler_location

pytestmark = [pytest.mark.slow, pytest.mark.dask]

SHORT = {
    "name": "sched",
    "trajectory": {"kind": "poly9", "duration_s": 0.06},
    "simulation": {"t_stop_s": 0.06, "output_step_s": 0.001},
    "sweep": {"grid": {"plant.platform_mass_kg": [0.4, 0.6]}, "variants": ["bs"]},
}


@pytest.fixture
def study_file(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(copy.deepcopy(SHORT), sort_keys=False))
    return path


@pytest.fixture
def http_server():
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


@pytest.fixture
def garbage_server():
    """Answers every connection with 64 bytes of 0xff at once (announces a 2^64-byte message)."""
    sock = socket.create_server(("127.0.0.1", 0))
    stop = threading.Event()

    def serve():
        sock.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                continue
            with conn:
                conn.sendall(b"\xff" * 64)
                time.sleep(0.2)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{sock.getsockname()[1]}"
    stop.set()
    thread.join(2)
    sock.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_http_server_is_refused_within_the_timeout(http_server, monkeypatch):
    monkeypatch.setattr(sweeprun, "CONNECT_TIMEOUT_S", 1.0)
    start = time.monotonic()
    with pytest.raises(SweepError, match="sent no dask handshake within 1 s.*not a dask scheduler.*Fix: start it"):
        probe_scheduler(http_server, timeout_s=1.0)
    assert time.monotonic() - start < 5.0


def test_a_service_answering_garbage_is_refused_without_allocating_what_it_announces(garbage_server):
    with pytest.raises(SweepError, match=r"no dask scheduler there \(it announced 18446744073709551615 bytes\)"):
        probe_scheduler(garbage_server, timeout_s=2.0)


@pytest.mark.parametrize(
    "address, problem",
    [
        ("ucx://127.0.0.1:8786", "the scheme ucx:// is not supported"),
        ("inproc://x", "the scheme inproc:// is not supported"),
        ("tcp://127.0.0.1", "not an address of the form tcp://HOST:PORT"),
        ("tcp://127.0.0.1:99999", "not an address of the form tcp://HOST:PORT"),
    ],
)
def test_other_schemes_and_malformed_addresses_are_refused_at_once(address, problem):
    with pytest.raises(SweepError, match=problem):
        scheduler_location(address)


def test_bare_host_port_means_tcp():
    assert scheduler_location("127.0.0.1:8786") == ("127.0.0.1", 8786)
    assert scheduler_location("tcp://[::1]:8786") == ("::1", 8786)


def test_nothing_listening_is_refused():
    with pytest.raises(SweepError, match="no dask scheduler there"):
        probe_scheduler(f"tcp://127.0.0.1:{_free_port()}", timeout_s=2.0)


@pytest.mark.parametrize("which", ["http", "garbage", "ucx"])
def test_sweep_command_fails_fast_with_exit_2_and_writes_nothing(
    which, study_file, tmp_path, http_server, garbage_server, monkeypatch
):
    monkeypatch.setattr(sweeprun, "CONNECT_TIMEOUT_S", 1.0)
    address = {"http": http_server, "garbage": garbage_server, "ucx": "ucx://127.0.0.1:8786"}[which]
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(study_file), "--out", str(out), "--scheduler", address])
    assert result.exit_code == 2, result.output
    assert "internal error" not in result.output and "Traceback" not in result.output
    assert f"--scheduler {address}" in result.output and "Fix:" in result.output
    assert not out.exists() or os.listdir(out) == []  # no empty runs.parquet/, no manifest


def test_run_sweep_leaves_an_existing_folder_as_it_was(study_file, tmp_path, http_server, monkeypatch):
    monkeypatch.setattr(sweeprun, "CONNECT_TIMEOUT_S", 0.5)
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(SweepError):
        run_sweep(load_sweep(study_file), out, scheduler=http_server)
    assert os.listdir(out) == []


def test_a_local_cluster_that_fails_to_start_is_a_message_with_exit_1(study_file, tmp_path, monkeypatch):
    import dask.distributed

    def nanny_fails(*args, **kwargs):
        raise RuntimeError("Nanny failed to start.")  # what killing a worker while it starts gives

    monkeypatch.setattr(dask.distributed, "LocalCluster", nanny_fails)
    result = CliRunner().invoke(
        app, ["sweep", str(study_file), "--out", str(tmp_path / "out"), "--no-compile", "--workers", "1"]
    )
    assert result.exit_code == 1, result.output
    message = " ".join(result.output.split())
    assert (
        "the local dask cluster of 1 worker processes did not start (RuntimeError: Nanny failed to start.)" in message
    )
    assert "internal error" not in message and "Fix: run the same command again" in message
    assert not (tmp_path / "out").exists()


def _sweep_process(study_file: Path, out: Path) -> subprocess.Popen:
    """`pm3rrr sweep` in a session of its own (so a signal can go to its whole process group, as
    Ctrl-C at a terminal does), with SIGINT at its default (a background job may inherit SIG_IGN)."""
    return subprocess.Popen(
        [
            str(Path(sys.executable).with_name("pm3rrr")),
            "sweep",
            str(study_file),
            "--out",
            str(out),
            "--no-compile",
            "--workers",
            "2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def _workers(pid: int) -> list[str]:
    """The worker processes ``pid`` has spawned (Linux /proc: each thread lists the children it
    started; a worker runs multiprocessing's spawn_main, the resource tracker does not)."""
    found = []
    for path in Path(f"/proc/{pid}/task").glob("*/children"):
        try:
            for child in path.read_text().split():
                if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                    found.append(child)
        except OSError:
            pass
    return found


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc to see the workers start")
@pytest.mark.parametrize("signum, to_group", [(signal.SIGINT, True), (signal.SIGTERM, False)])
def test_an_interrupt_while_the_cluster_starts_exits_130_without_a_traceback(signum, to_group, tmp_path):
    out = tmp_path / "out"
    study_file = tmp_path / "sweep.yaml"
    data = copy.deepcopy(SHORT)
    data["sweep"]["grid"] = {"plant.platform_mass_kg": {"linspace": [0.3, 0.8, 6]}}
    study_file.write_text(yaml.safe_dump(data, sort_keys=False))
    proc = _sweep_process(study_file, out)
    deadline = time.monotonic() + 60
    while len(_workers(proc.pid)) < 2:  # both worker processes spawned: they import, the cluster starts
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
        time.sleep(0.02)
    time.sleep(0.2)
    if to_group:
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    rest, _ = proc.communicate(timeout=120)
    output = rest.decode(errors="replace")
    assert proc.returncode == 130, output
    assert "Traceback" not in output and "KeyboardInterrupt" not in output and "internal error" not in output
    assert "finished runs were kept" in output and "Fix: run the same command again" in output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["interrupted"] is True and manifest["counts"]["planned"] == 6
    assert manifest["counts"]["not_run"] >= 1
