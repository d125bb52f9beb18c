"""A real dask cluster on this machine: ``dask scheduler`` and ``dask worker`` processes on 127.0.0.1.

What the tests and ``benchmarks/bench_sweep.py`` run ``pm3rrr sweep --scheduler`` against: the
processes of the venv's ``dask`` command line, each worker with a function cache of its own (an empty
folder, as on another machine), always torn down (the whole process group of each, even when the
body raised).  :meth:`LoopbackCluster.cpu_seconds` counts the CPU of every process of the cluster,
the workers' compilers included.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

START_TIMEOUT_S = 60.0  # for the scheduler and every worker to be up
STOP_TIMEOUT_S = 10.0  # after SIGTERM, before SIGKILL


@dataclass
class LoopbackCluster:
    address: str
    caches: list[Path]  # each worker's PM3RRR_CACHE_DIR
    logs: list[Path]  # the scheduler's, then each worker's output
    processes: list[subprocess.Popen] = field(default_factory=list)

    def pids(self) -> list[int]:
        """Every live process of the cluster: the scheduler, each worker's nanny and its children."""
        import psutil

        found: list[int] = []
        for proc in self.processes:
            try:
                root = psutil.Process(proc.pid)
                found += [root.pid, *(child.pid for child in root.children(recursive=True))]
            except psutil.NoSuchProcess:
                pass
        return found

    def cpu_seconds(self) -> float:
        """User + system CPU [s] of every live process of the cluster and of the children they reaped."""
        import psutil

        total = 0.0
        for pid in self.pids():
            try:
                t = psutil.Process(pid).cpu_times()
                total += t.user + t.system + t.children_user + t.children_system
            except psutil.NoSuchProcess:
                pass
        return total

    def output(self) -> str:
        """The processes' output so far (for a failure's message)."""
        return "\n".join(
            f"--- {log.name}\n{log.read_text(errors='replace')[-4000:]}" for log in self.logs if log.exists()
        )


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_for_workers(address: str, workers: int, cluster: LoopbackCluster, deadline: float) -> None:
    from dask.distributed import Client

    while True:
        for proc in cluster.processes:
            if proc.poll() is not None:
                raise RuntimeError(f"a process of the loopback cluster exited ({proc.args!r}):\n{cluster.output()}")
        try:
            with Client(address, timeout="5s") as client:
                client.wait_for_workers(workers, timeout=max(1.0, deadline - time.monotonic()))
                return
        except (OSError, TimeoutError) as exc:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the loopback cluster did not start ({exc}):\n{cluster.output()}") from None
            time.sleep(0.2)


@contextmanager
def loopback_cluster(
    folder: Path, workers: int = 2, worker_env: dict[str, str] | None = None
) -> Iterator[LoopbackCluster]:
    """``dask scheduler`` and ``workers`` ``dask worker --nthreads 1`` processes on 127.0.0.1 (free
    ports, no dashboards), each worker with ``folder/worker<k>-cache`` as its empty function cache and
    ``worker_env`` added to its environment; stopped afterwards, whatever happened."""
    dask = str(Path(sys.executable).with_name("dask"))
    folder.mkdir(parents=True, exist_ok=True)
    address = f"tcp://127.0.0.1:{free_port()}"
    caches = [folder / f"worker{k}-cache" for k in range(workers)]
    logs = [folder / "scheduler.log", *(folder / f"worker{k}.log" for k in range(workers))]
    cluster = LoopbackCluster(address, caches, logs)
    commands = [
        ([dask, "scheduler", "--host", "127.0.0.1", "--port", address.rpartition(":")[2], "--no-dashboard"], {}),
        *(
            (
                [
                    dask,
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                    "--name",
                    f"w{k}",
                ],
                {"PM3RRR_CACHE_DIR": str(cache), **(worker_env or {})},
            )
            for k, cache in enumerate(caches)
        ),
    ]
    try:
        for (command, env), log in zip(commands, logs):
            with open(log, "wb") as sink:  # the child keeps its own descriptor
                cluster.processes.append(
                    subprocess.Popen(
                        command,
                        env={**os.environ, **env},
                        stdout=sink,
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                        start_new_session=True,  # a process group each: stopped with its children
                    )
                )
        _wait_for_workers(address, workers, cluster, time.monotonic() + START_TIMEOUT_S)
        yield cluster
    finally:
        _stop(cluster.processes)


def _stop(processes: list[subprocess.Popen]) -> None:
    """SIGTERM to each process group (workers first, the scheduler last), SIGKILL to what remains."""
    for proc in reversed(processes):
        _signal_group(proc, signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for proc in reversed(processes):
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
        _signal_group(proc, signal.SIGKILL)  # the group's other members (a worker left by its nanny)
        proc.wait()


def _signal_group(proc: subprocess.Popen, signum: int) -> None:
    try:
        os.killpg(proc.pid, signum)
    except (ProcessLookupError, PermissionError):
        pass
