"""The compiled integrator (``c/ivp.c``): adaptive Radau IIA on a system's compiled library.

:func:`integrate_compiled` integrates a system whose ``dynamics`` (and, with discrete memory,
``update``) the cache holds compiled (:mod:`.compiler`), entirely in C: the right-hand side,
its finite-difference Jacobian, the LU factors, the step-size control, the dense output on the
output grid and the sample instants at which the memory is updated.  Python calls the solver
a few times per run (to report progress and honour Ctrl-C), not once per step.

The integrator library is built from its two C files once per machine, into the function cache,
by the system C compiler (0.5 CPU-s measured), checked like the loops' libraries before it is
loaded (whole ELF file, recorded checksum, its symbols; a damaged one is rebuilt), and loaded once
per process.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cache import cache_root, cache_warning, file_sha, library_problem, read_manifest
from .solver import SolverLimits, SolverStats, failure

C_DIR = Path(__file__).parent / "c"
SOURCES = ("ivp.c", "ivp.h")
METHOD = "radau5"
#: chunks of simulated time per call into C, so progress is reported and Ctrl-C is seen
PROGRESS_CALLS = 50

_STATUS = {
    -1: "the step size fell below the floating-point resolution of t (the loop is too stiff or singular)",
    -4: "the right-hand side or the memory update was not finite",
    -5: "the iteration matrix was singular",
    -6: "the problem is malformed",
}
PM3_RUNNING, PM3_DONE, PM3_MAX_STEPS, PM3_MAX_WALL_TIME = 0, 1, -2, -3


class _Problem(ctypes.Structure):
    _fields_ = [
        ("n_x", ctypes.c_int),
        ("n_u", ctypes.c_int),
        ("n_p", ctypes.c_int),
        ("n_d", ctypes.c_int),
        ("dynamics", ctypes.c_void_p),
        ("dynamics_work", ctypes.c_void_p),
        ("update", ctypes.c_void_p),
        ("update_work", ctypes.c_void_p),
        ("u", ctypes.c_void_p),
        ("p", ctypes.c_void_p),
        ("x0", ctypes.c_void_p),
        ("d0", ctypes.c_void_p),
        ("t_stop_s", ctypes.c_double),
        ("sample_period_s", ctypes.c_double),
        ("rtol", ctypes.c_double),
        ("atol", ctypes.c_void_p),
        ("nominal", ctypes.c_void_p),
        ("max_step_s", ctypes.c_double),
        ("max_steps", ctypes.c_longlong),
        ("max_wall_time_s", ctypes.c_double),
        ("n_out", ctypes.c_int),
        ("t_out", ctypes.c_void_p),
        ("x_out", ctypes.c_void_p),
        ("d_out", ctypes.c_void_p),
    ]


class _Stats(ctypes.Structure):
    _fields_ = [(name, ctypes.c_longlong) for name in ("steps", "rejected", "nfev", "njev", "nlu", "updates")] + [
        ("t_s", ctypes.c_double)
    ]


class NativeError(RuntimeError):
    """The integrator library could not be built or loaded (the scipy methods still serve)."""


_LOCK = threading.Lock()
_SOLVER: ctypes.CDLL | None = None


def _source_digest() -> str:
    h = hashlib.sha256()
    for name in SOURCES:
        h.update((C_DIR / name).read_bytes())
    return h.hexdigest()[:16]


def solver_path() -> Path:
    """Where the integrator library is (or will be) in the cache: ``ivp-<source digest>/ivp.so``."""
    return cache_root() / f"ivp-{_source_digest()}" / "ivp.so"


def available() -> bool:
    """Whether the integrator can be used here (built or buildable, and loadable); a failure is
    warned about once, and the engine falls back to scipy's Radau."""
    global _UNAVAILABLE
    if _UNAVAILABLE is None:
        try:
            solver_library()
            _UNAVAILABLE = ""
        except (NativeError, OSError) as exc:
            _UNAVAILABLE = str(exc)
            cache_warning(f"the compiled integrator is not available ({exc}); the runs use scipy's Radau")
    return not _UNAVAILABLE


_UNAVAILABLE: str | None = None


#: the functions the integrator library exports (checked after it is loaded)
SOLVER_SYMBOLS = ("pm3_ivp_new", "pm3_ivp_advance", "pm3_ivp_stats", "pm3_ivp_state", "pm3_ivp_free")


def solver_problem(path: Path) -> str | None:
    """Why the cached integrator at ``path`` must not be loaded, or None: checked as the loops'
    libraries are (a whole ELF shared library, its SHA-256 as recorded when it was built), so a
    truncated file (SIGBUS on load), flipped code bytes (SIGILL) or another library in its place is
    rebuilt instead of crashing every later run."""
    try:
        manifest = read_manifest(path.parent)
        recorded = manifest["files"][path.name]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"its manifest is missing or damaged ({exc})"
    problem = library_problem(path)
    if problem:
        return problem
    try:
        if file_sha(path) != recorded:
            return "its checksum is not the one recorded when it was built"
    except OSError as exc:
        return str(exc)
    return None


def _build_solver(folder: Path) -> None:
    """Compile the integrator into ``folder`` (atomically: a temporary folder renamed into place)."""
    if shutil.which("gcc") is None:
        raise NativeError("no C compiler (gcc) on PATH: install gcc, or choose simulation.method: Radau")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        cmd = ["gcc", "-O2", "-ffp-contract=off", "-fPIC", "-shared", str(C_DIR / "ivp.c"), "-o"]
        done = subprocess.run([*cmd, str(tmp / "ivp.so"), "-lm"], capture_output=True, text=True)
        if done.returncode != 0:
            raise NativeError(f"gcc failed on the integrator: {done.stderr.strip()[:300]}")
        (tmp / "manifest.json").write_text(json.dumps({"files": {"ivp.so": file_sha(tmp / "ivp.so")}}))
        try:
            tmp.rename(folder)
        except OSError:  # another process built it first
            pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _load_solver(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    missing = [name for name in SOLVER_SYMBOLS if not hasattr(lib, name)]
    if missing:
        raise NativeError(f"{path} does not export {', '.join(missing)}")
    lib.pm3_ivp_new.restype = ctypes.c_void_p
    lib.pm3_ivp_new.argtypes = [ctypes.POINTER(_Problem)]
    lib.pm3_ivp_advance.restype = ctypes.c_int
    lib.pm3_ivp_advance.argtypes = [ctypes.c_void_p, ctypes.c_double]
    lib.pm3_ivp_stats.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Stats)]
    lib.pm3_ivp_state.restype = ctypes.POINTER(ctypes.c_double)
    lib.pm3_ivp_state.argtypes = [ctypes.c_void_p]
    lib.pm3_ivp_free.argtypes = [ctypes.c_void_p]
    return lib


def solver_library() -> ctypes.CDLL:
    """The integrator, built into the cache on first use (atomically), checked before every load
    (:func:`_solver_problem`; a damaged one is rebuilt, with a warning), loaded once per process."""
    global _SOLVER
    with _LOCK:
        if _SOLVER is not None:
            return _SOLVER
        path = solver_path()
        problem = solver_problem(path) if path.parent.exists() else "not built yet"
        if problem:
            if path.parent.exists():  # builds are renamed into place whole: this one was damaged since
                cache_warning(f"the compiled integrator {path} is built again: {problem}")
                shutil.rmtree(path.parent, ignore_errors=True)
            _build_solver(path.parent)
            problem = solver_problem(path)
            if problem:
                raise NativeError(f"the integrator just built at {path} does not check: {problem}")
        _SOLVER = _load_solver(path)
        return _SOLVER


@dataclass(frozen=True)
class CompiledFunction:
    """A function in a compiled library: its file and its C symbol (CasADi's calling convention)."""

    path: Path
    symbol: str

    def pointers(self) -> tuple[int, int]:
        lib = _loaded(self.path)
        return (
            ctypes.cast(getattr(lib, self.symbol), ctypes.c_void_p).value or 0,
            ctypes.cast(getattr(lib, f"{self.symbol}_work"), ctypes.c_void_p).value or 0,
        )


_LOADED: dict[Path, ctypes.CDLL] = {}


def _loaded(path: Path) -> ctypes.CDLL:
    if path not in _LOADED:
        _LOADED[path] = ctypes.CDLL(str(path))
    return _LOADED[path]


@dataclass
class NativeSolution:
    """States (n, n_x) and memory (n, n_d) on the output grid ``t`` [s]."""

    t: np.ndarray
    x: np.ndarray
    d: np.ndarray
    stats: SolverStats
    updates: int  # sample instants handled
    rejected: int  # steps rejected (error test or Newton)


def _vector(values, size: int) -> np.ndarray:
    arr = np.ascontiguousarray(np.broadcast_to(np.asarray(values, float), (size,)), dtype=float)
    return arr.copy()


def integrate_compiled(
    dynamics: CompiledFunction,
    x0: np.ndarray,
    t_stop: float,
    *,
    params: np.ndarray,
    t_eval: np.ndarray,
    rtol: float,
    atol: float | np.ndarray,
    nominal: np.ndarray,
    n_inputs: int = 0,
    update: CompiledFunction | None = None,
    d0: np.ndarray | None = None,
    sample_period_s: float = 0.0,
    max_step: float = np.inf,
    state_names: tuple[str, ...] | None = None,
    limits: SolverLimits | None = None,
    on_time: Callable[[float], None] | None = None,
) -> NativeSolution:
    """Integrate the compiled system ``x' = f(t, x, 0, params, d)`` on [0, t_stop] [s] in C.

    With ``update`` and ``sample_period_s`` = T > 0 the memory d (from ``d0``) is replaced by
    ``update(t, x, 0, params, d)`` at every instant k T (k = 0, 1, ...; k T <= t_stop), steps end
    exactly there, and the output rows at an instant hold the memory after its update.  ``atol``
    per state; ``nominal`` (the states' typical sizes) scales the finite-difference increments.
    Raises :class:`~.solver.SolverFailure` as :func:`~.solver.integrate` does."""
    lib = solver_library()
    limits = limits or SolverLimits()
    x0 = _vector(x0, len(x0))
    n_x = x0.size
    d0 = np.zeros(0) if d0 is None else _vector(d0, len(d0))
    if d0.size and (update is None or not sample_period_s > 0):
        raise ValueError("a system with memory needs its compiled update and a sample period > 0")
    t_eval = np.ascontiguousarray(t_eval, float)
    if t_eval.size and (np.any(np.diff(t_eval) <= 0) or t_eval[0] < 0 or t_eval[-1] > t_stop):
        raise ValueError("t_eval must increase strictly inside [0, t_stop]")
    keep = {
        "u": np.zeros(max(n_inputs, 1)),
        "p": np.ascontiguousarray(params, float),
        "x0": x0,
        "d0": d0 if d0.size else np.zeros(1),
        "atol": _vector(atol, n_x),
        "nominal": np.maximum(_vector(nominal, n_x), 1e-300),
        "t_out": t_eval,
        "x_out": np.zeros((t_eval.size, n_x)),
        "d_out": np.zeros((t_eval.size, max(d0.size, 1))),
    }
    dyn, dyn_work = dynamics.pointers()
    upd, upd_work = update.pointers() if update is not None and d0.size else (0, 0)

    def ptr(name: str) -> int:
        return keep[name].ctypes.data

    problem = _Problem(
        n_x,
        n_inputs,
        keep["p"].size,
        d0.size,
        dyn,
        dyn_work,
        upd or None,
        upd_work or None,
        ptr("u"),
        ptr("p"),
        ptr("x0"),
        ptr("d0"),
        float(t_stop),
        float(sample_period_s),
        float(rtol),
        ptr("atol"),
        ptr("nominal"),
        float(max_step) if np.isfinite(max_step) else 0.0,
        int(limits.max_steps or 0),
        float(limits.max_wall_time_s or 0.0),
        t_eval.size,
        ptr("t_out"),
        ptr("x_out"),
        ptr("d_out"),
    )
    start = time.perf_counter()
    handle = lib.pm3_ivp_new(ctypes.byref(problem))
    if not handle:
        raise NativeError("the integrator could not allocate its memory")
    try:
        status = PM3_RUNNING
        for k in range(1, PROGRESS_CALLS + 1):
            status = lib.pm3_ivp_advance(handle, t_stop * k / PROGRESS_CALLS)
            if on_time:
                on_time(_stats(lib, handle).t_s)
            if status != PM3_RUNNING:
                break
        raw = _stats(lib, handle)
        state = np.ctypeslib.as_array(lib.pm3_ivp_state(handle), shape=(n_x,)).copy()
    finally:
        lib.pm3_ivp_free(handle)
    wall = time.perf_counter() - start
    ok = status == PM3_DONE
    limited = status in (PM3_MAX_STEPS, PM3_MAX_WALL_TIME)
    message = "The solver successfully reached the end of the integration interval."
    if not ok:  # a limit: the C side checked it; the message is the scipy path's
        message = (limits.stopped(int(raw.steps), wall) if limited else None) or _STATUS.get(status, f"status {status}")
    stats = SolverStats(METHOD, int(raw.steps), int(raw.nfev), int(raw.njev), int(raw.nlu), wall, ok, message)
    if not ok:
        raise failure(stats, float(raw.t_s), state, keep["atol"], state_names, limited)
    return NativeSolution(
        t_eval, keep["x_out"], keep["d_out"][:, : d0.size], stats, int(raw.updates), int(raw.rejected)
    )


def _stats(lib: ctypes.CDLL, handle: int) -> _Stats:
    out = _Stats()
    lib.pm3_ivp_stats(handle, ctypes.byref(out))
    return out
