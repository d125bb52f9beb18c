"""Run a sweep on dask.distributed: a local cluster of worker processes, or an existing scheduler.

:func:`run_sweep` skips the runs the folder already holds (same key), submits the others, one
task per distinct run, and stores each row as it finishes (:class:`~.sweepstore.SweepStore`).  A run
that fails is a row with its reason; the sweep goes on.  KeyboardInterrupt (Ctrl-C, or SIGTERM
turned into one by the CLI) cancels what is queued, writes every finished run and the manifest
(``interrupted: true``) and returns; running the same sweep again completes it.

Each worker is a process with one thread (CasADi and numpy are not shared between threads of a
run); N defaults to the machine's cores.  :func:`dask_client` and :func:`prepare_workers` are also
used by :mod:`.margin`.  The workers of an existing cluster get the loops the client compiled
(:mod:`.compiled`); every row records how its run was evaluated (``evaluation``, ``compiled``).
"""

from __future__ import annotations

import logging
import os
import shlex
import shutil
import socket
import struct
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

from pm3rrr.study.definitions.limits import MAX_SWEEP_WORKERS

from .compiled import loop_entries, ship
from .plan import PlannedRun, SweepPlan
from .store import SweepStore, check_sweep_dir, finished_runs
from .task import error_row, run_task

MAX_WORKERS = MAX_SWEEP_WORKERS  # local worker processes at most
#: dask's loggers, quiet while a cluster starts or stops (its tracebacks say nothing to a user)
DASK_LOGGERS = ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.core", "tornado", "asyncio")
CONNECT_TIMEOUT_S = 10.0  # to reach an existing scheduler and read its handshake, in all
#: a dask handshake is a few hundred bytes; a larger announced size is not dask speaking
MAX_HANDSHAKE_BYTES = 1 << 20
SCHEDULER_FIX = (
    "Fix: start it (`dask scheduler`, then `dask worker ADDRESS --nthreads 1` on each machine, with "
    "pm3rrr installed), check the address and port, or leave out --scheduler for a local cluster"
)


class SweepError(RuntimeError):
    """The sweep could not start (no cluster); the message names the cause and the fix.  ``bad_input``:
    the user's address or option is at fault (exit code 2), else the cluster failed (exit code 1)."""

    def __init__(self, message: str, bad_input: bool = True):
        super().__init__(message)
        self.bad_input = bad_input


@dataclass
class ClusterInfo:
    kind: str  # "local" | "scheduler"
    address: str
    workers: int
    threads_per_worker: int
    #: the compiled cache entries shipped to the workers (an existing cluster; a local one shares this cache)
    shipped: list[str] = field(default_factory=list)


@dataclass
class SweepOutcome:
    out_dir: Path
    planned: int = 0
    reused: int = 0
    ran: int = 0
    ok: int = 0
    failed: int = 0
    error: int = 0
    not_run: int = 0
    interrupted: bool = False
    cluster: ClusterInfo | None = None
    wall_time_s: float = 0.0
    failures: list[dict] = field(default_factory=list)  # {"point", "variant", "status", "reason"}
    evaluated: dict[str, str] = field(default_factory=dict)  # run key -> how it was evaluated (run or reused)

    def evaluations(self) -> dict[str, int]:
        """How many of the planned runs were evaluated each way (``radau5/compiled``: n, ...)."""
        counts: dict[str, int] = {}
        for how in self.evaluated.values():
            counts[how] = counts.get(how, 0) + 1
        return dict(sorted(counts.items()))


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def scheduler_location(address: str) -> tuple[str, int]:
    """(host, port) of a dask scheduler address: ``tcp://host:port`` or ``host:port``.  Other schemes
    (ucx://, tls://, inproc://, ...) raise :class:`SweepError`: pm3rrr's sweeps use plain TCP."""
    scheme, sep, location = address.strip().partition("://")
    if not sep:
        scheme, location = "tcp", address.strip()
    if scheme != "tcp":
        raise SweepError(
            f"--scheduler {address}: the scheme {scheme}:// is not supported; pm3rrr connects to a "
            "dask scheduler over plain TCP. Fix: give its address as tcp://HOST:PORT "
            "(e.g. tcp://127.0.0.1:8786)"
        )
    host, _, port = location.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SweepError(
            f"--scheduler {address}: not an address of the form tcp://HOST:PORT. "
            "Fix: give host and port, e.g. tcp://127.0.0.1:8786"
        )
    return host, int(port)


def _recv_exactly(sock: socket.socket, n: int, deadline: float) -> bytes:
    data = bytearray()
    while len(data) < n:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        chunk = sock.recv(min(n - len(data), 65536))
        if not chunk:
            raise ConnectionError("the connection was closed")
        data += chunk
    return bytes(data)


def probe_scheduler(address: str, timeout_s: float | None = None) -> None:
    """Check within ``timeout_s`` that a dask scheduler answers at ``address``: connect and read the
    handshake it sends first (dask's frame format: a uint64 byte count, a frame count, the frame
    lengths, then msgpack), bounded in size and time.  An HTTP server (which waits for a request),
    a service that answers with something else, or no service raise :class:`SweepError`; nothing
    is allocated from the bytes read before they are checked."""
    from distributed.protocol import loads

    host, port = scheduler_location(address)
    timeout_s = CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
    deadline = time.monotonic() + timeout_s
    where = f"--scheduler {address}"
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            (total,) = struct.unpack("<Q", _recv_exactly(sock, 8, deadline))
            if not 16 <= total <= MAX_HANDSHAKE_BYTES:
                raise ValueError(f"it announced {total} bytes")
            body = _recv_exactly(sock, total, deadline)
    except TimeoutError:
        raise SweepError(
            f"{where}: something accepts connections there but sent no dask handshake within "
            f"{timeout_s:g} s (an HTTP server or another service, not a dask scheduler). "
            f"{SCHEDULER_FIX}"
        ) from None
    except (OSError, ValueError) as exc:
        raise SweepError(f"{where}: no dask scheduler there ({exc}). {SCHEDULER_FIX}") from None
    try:
        (n_frames,) = struct.unpack_from("<Q", body)
        if not 1 <= n_frames <= 64 or 8 * (n_frames + 1) > len(body):
            raise ValueError(f"{n_frames} frames")
        lengths = struct.unpack_from(f"<{n_frames}Q", body, 8)
        offset, frames = 8 * (n_frames + 1), []
        for length in lengths:
            if offset + length > len(body):
                raise ValueError("frames longer than the message")
            frames.append(body[offset : offset + length])
            offset += length
        handshake = loads(frames, deserialize=False)
        if not isinstance(handshake, dict) or "compression" not in handshake:
            raise ValueError("the message is no dask handshake")
    except Exception as exc:  # any decoding failure means: not dask's protocol
        raise SweepError(
            f"{where}: the service there does not speak dask's protocol ({type(exc).__name__}: {exc}). {SCHEDULER_FIX}"
        ) from None


@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator[tuple[object, ClusterInfo]]:
    """A dask Client: connected to ``scheduler`` (an address such as tcp://host:8786), or to a new
    LocalCluster of ``workers`` single-threaded processes (default: the cores); closed afterwards."""
    from dask.distributed import Client

    cluster = None
    if scheduler:
        probe_scheduler(scheduler)
        client = None
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            info = client.scheduler_info()
        except Exception as exc:  # the probe read a handshake: a peer that then did not serve as a scheduler
            if client is not None:
                _close_quietly(client)
            reason = str(exc) or f"no answer within {CONNECT_TIMEOUT_S:g} s after its handshake"
            raise SweepError(
                f"--scheduler {scheduler}: the peer there sent dask's handshake but did not serve as a scheduler "
                f"({type(exc).__name__}: {reason}). {SCHEDULER_FIX}"
            ) from None
        threads = [w.get("nthreads", 1) for w in info.get("workers", {}).values()]
        cluster_info = ClusterInfo("scheduler", scheduler, len(threads), max(threads, default=0))
    else:
        n = workers or default_workers()
        if not 1 <= n <= MAX_WORKERS:
            raise SweepError(f"--workers {n}: use between 1 and {MAX_WORKERS} worker processes")
        cluster, client = _start_local(n)
        cluster_info = ClusterInfo("local", cluster.scheduler_address, n, 1)
    try:
        yield client, cluster_info
    finally:
        _close_quietly(client)
        if cluster is not None:
            _close_quietly(cluster)


def _start_local(n: int):
    """A LocalCluster of ``n`` single-threaded worker processes and its Client.  A start that fails (a
    worker killed while it starts, no memory) raises :class:`SweepError`; an interruption
    (KeyboardInterrupt, also SIGTERM through the CLI) closes what had started and propagates."""
    from dask.distributed import Client, LocalCluster
    from distributed.deploy.spec import SpecCluster

    before = set(SpecCluster._instances)  # dask's registry, closed again at exit
    try:
        with _quiet_dask(), _workers_ignore_sigint():
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, silence_logs=logging.ERROR, dashboard_address=":0"
            )  # a free port: two sweeps at once do not clash
            client = Client(cluster)
        return cluster, client
    except BaseException as exc:
        # the cluster (half) started by this call: closed here and taken out of dask's registry, whose
        # close at exit would otherwise print a traceback (AssertionError: Status.init)
        for started in set(SpecCluster._instances) - before:
            _close_quietly(started)
            SpecCluster._instances.discard(started)
        for name in DASK_LOGGERS:  # its abandoned tasks report themselves when collected, up to the exit
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        raise SweepError(
            f"the local dask cluster of {n} worker processes did not start ({type(exc).__name__}: "
            f"{exc}). Fix: run the same command again (the runs already stored are reused); if it "
            "keeps failing, try fewer --workers or check the free memory",
            bad_input=False,
        ) from None


@contextmanager
def _workers_ignore_sigint():
    """Worker processes spawned meanwhile ignore SIGINT: a Ctrl-C at the terminal goes to the whole
    process group, and only this process should act on it (it cancels the runs and closes the
    cluster) instead of every worker printing its own KeyboardInterrupt traceback.  SIG_IGN is the
    one disposition that survives exec, so the workers' interpreter is started through a two-line
    shell wrapper that sets it (``trap '' INT``) and execs Python; the usual interpreter is back
    for any process spawned later."""
    import multiprocessing.spawn as spawn

    if os.name != "posix" or not os.path.exists("/bin/sh"):
        yield
        return
    folder = Path(tempfile.mkdtemp(prefix="pm3rrr-workers-"))
    wrapper = folder / "python"
    previous = os.fsdecode(spawn.get_executable())
    wrapper.write_text(f"#!/bin/sh\ntrap '' INT\nexec {shlex.quote(previous)} \"$@\"\n")
    wrapper.chmod(0o755)
    spawn.set_executable(str(wrapper))
    try:
        yield
    finally:
        spawn.set_executable(previous)
        shutil.rmtree(folder, ignore_errors=True)


@contextmanager
def _quiet_dask():
    """dask's own loggers off while a cluster starts or stops: an interrupted start logs tracebacks
    of its background tasks that say nothing to a user (the CLI prints one message)."""
    loggers = [logging.getLogger(name) for name in DASK_LOGGERS]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


CLOSE_TIMEOUT_S = 10.0  # closing a client or a cluster that is stuck starting


def _close_quietly(closable) -> None:
    try:
        with _quiet_dask():
            closable.close(timeout=CLOSE_TIMEOUT_S)
    except BaseException:  # closing after a failed or interrupted start: nothing left to report
        pass


def planned_entry(run: PlannedRun) -> dict:
    return {"point": run.point.index, "variant": run.variant, "key": run.key, "values": run.point.values}


def prepare_workers(client, info: ClusterInfo, plan: SweepPlan, compile_loops: bool) -> None:
    """Before the first task: an existing cluster's workers get the loops this process's cache holds
    compiled (of the plan's variants on the base study's plant), written into their own caches
    (:func:`~.compiled.ship`; a local cluster shares this cache).  ``compile_loops`` False: nothing."""
    if compile_loops and info.kind == "scheduler":
        entries = loop_entries(plan.base, plan.variants)
        if ship(client, entries):
            info.shipped = [e.name for e in entries]


def record_evaluation(outcome: SweepOutcome, key: str, row: dict) -> None:
    how = row.get("evaluation")
    if isinstance(how, str) and how:
        outcome.evaluated[key] = how


def sweep_manifest(plan: SweepPlan, outcome: SweepOutcome, planned: list[dict]) -> dict:
    """What the manifest records of a sweep (the store adds the kind, time and versions)."""
    base = plan.base
    return {
        "study": base.name,
        "study_file": plan.study_file,
        "base_study_hash": base.digest(),
        "base_study": base.model_dump(mode="json"),
        "sweep_kind": plan.spec.kind,
        "sweep": plan.definition(),
        "fields": plan.fields,
        "variants": plan.variants,
        "labels": {
            c.name: {"label": c.label, "kind": c.kind, "reproduction": c.reproduction} for c in base.controllers
        },
        "t_d_s": base.trajectory.duration_s,
        "t_stop_s": base.simulation.t_stop_s,
        "points": len(plan.points) if plan.points else None,
        "counts": {k: getattr(outcome, k) for k in ("planned", "reused", "ran", "ok", "failed", "error", "not_run")},
        "evaluations": outcome.evaluations(),
        "interrupted": outcome.interrupted,
        "wall_time_s": round(outcome.wall_time_s, 3),
        "cluster": asdict(outcome.cluster) if outcome.cluster else None,
        "planned": [{**entry, "evaluation": outcome.evaluated.get(entry["key"])} for entry in planned],
    }


class RunQueue:
    """Submit runs to the cluster (one task per distinct key) and store each row as it finishes."""

    def __init__(
        self,
        client,
        store: SweepStore,
        outcome: SweepOutcome,
        timeseries: bool,
        on_result: Callable[[dict], None] | None,
        compile_missing: bool = False,
        probe: dict | None = None,
    ):
        from dask.distributed import as_completed

        self.client, self.store, self.outcome = client, store, outcome
        self.timeseries, self.on_result = timeseries, on_result
        self.compile_missing = compile_missing
        self.probe = probe  # a margin probe's extra columns (task.stability_columns)
        self.waiting: dict[str, list[PlannedRun]] = {}  # key -> runs sharing it
        self.futures: dict[object, str] = {}
        self.completed = as_completed()

    def submit(self, run: PlannedRun) -> None:
        if run.key in self.waiting:
            self.waiting[run.key].append(run)
            return
        self.waiting[run.key] = [run]
        future = self.client.submit(
            run_task,
            run.point.study,
            run.variant,
            run.key,
            self.timeseries,
            self.compile_missing,
            self.probe,
            key=f"pm3rrr-{run.variant}-{run.key[:24]}",
            pure=False,
        )
        self.futures[future] = run.key
        self.completed.add(future)

    def pending(self) -> int:
        return sum(len(runs) for runs in self.waiting.values())

    def rows(self) -> Iterator[tuple[PlannedRun, dict]]:
        """(run, row) for each planned run as its task finishes."""
        for future in self.completed:
            key = self.futures.pop(future)
            runs = self.waiting.pop(key)
            try:
                result = future.result()
            except Exception as exc:  # the task raised, or its worker was lost: recorded, the sweep goes on
                result = error_row(key, runs[0].variant, runs[0].point.study.controller(runs[0].variant).kind, exc)
            frame = result.pop("timeseries", None)
            if frame is not None:
                self.store.write_timeseries(runs[0].variant, key, frame)
            self.outcome.ran += 1
            record_evaluation(self.outcome, key, result)
            for run in runs:
                row = {**result, "point": run.point.index, **run.point.values}
                self.store.add(row)
                self._count(row)
                if self.on_result:
                    self.on_result(row)
                yield run, row

    def _count(self, row: dict) -> None:
        status = row["status"]
        setattr(self.outcome, status, getattr(self.outcome, status) + 1)
        if status != "ok":
            self.outcome.failures.append({k: row.get(k) for k in ("point", "variant", "status", "reason")})

    def cancel(self) -> None:
        if self.futures:
            self.client.cancel(list(self.futures))
        self.outcome.not_run = self.pending()


def run_sweep(
    plan: SweepPlan,
    out_dir: Path | str,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    timeseries: bool = False,
    on_start: Callable[[int, int], None] | None = None,
    on_result: Callable[[dict], None] | None = None,
    flush_every: int = 25,
    compile_loops: bool = True,
) -> SweepOutcome:
    """Run every (point, variant) of a grid or random sweep that ``out_dir`` does not already hold.

    ``on_start(to_run, reused)`` is called once the cluster is up; ``on_result(row)`` with each
    finished run's row.  ``compile_loops``: ship the loops compiled in this process's cache to an
    existing cluster's workers (:func:`prepare_workers`) and let a worker compile a loop its cache
    still lacks; False: the workers use what their caches hold, interpreted otherwise.  Returns the
    counts; the rows, time series and manifest are on disk."""
    started = time.perf_counter()
    out_dir = check_sweep_dir(out_dir, plan.base.name)
    outcome = SweepOutcome(out_dir)
    runs = plan.runs()
    planned = [planned_entry(r) for r in runs]
    outcome.planned = len(runs)
    store = SweepStore(out_dir, plan.fields, flush_every)  # writes nothing until a run has finished
    done = finished_runs(out_dir)
    todo = [r for r in runs if r.key not in done]
    outcome.reused = len(runs) - len(todo)
    for r in runs:
        if r.key in done:
            record_evaluation(outcome, r.key, done[r.key])
    if not todo:
        if on_start:
            on_start(0, outcome.reused)
        store.write_manifest(sweep_manifest(plan, outcome, planned))
        return outcome
    try:
        with dask_client(workers, scheduler) as (client, info):
            outcome.cluster = info
            prepare_workers(client, info, plan, compile_loops)
            queue = RunQueue(client, store, outcome, timeseries, on_result, compile_loops)
            if on_start:
                on_start(len(todo), outcome.reused)
            try:
                for run in todo:
                    queue.submit(run)
                for _ in queue.rows():
                    pass
            except KeyboardInterrupt:
                outcome.interrupted = True
                queue.cancel()
            finally:
                store.flush()
                outcome.wall_time_s = time.perf_counter() - started
                store.write_manifest(sweep_manifest(plan, outcome, planned))
    except KeyboardInterrupt:  # while the cluster started (or closed): every run not stored is not run
        if not outcome.interrupted:
            outcome.interrupted = True
            outcome.not_run = len(todo) - outcome.ran
            outcome.wall_time_s = time.perf_counter() - started
            store.flush()
            store.write_manifest(sweep_manifest(plan, outcome, planned))
    return outcome
