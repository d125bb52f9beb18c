"""Systems with named, unit-carrying ports: x' = f(t, x, u, p, d), y = g(t, x, u, p, d), d+ = h(...).

A :class:`System` is the one place where a model's facts live: the names, units,
descriptions and typical sizes of its states, the names of its input and output ports, the
layout, units and bounds of its parameter vector, its discrete memory and the rule it starts
by.  Its CasADi functions share one signature, in the spirit of python-control's I/O systems
and Drake's declared ports and discrete state::

    dynamics(t, x, u, p, d) -> (xdot, y)
    outputs(t, x, p, d) -> y               (systems without feedthrough only)
    update(t, x, u, p, d) -> d_next        (systems with memory only)

``u`` is the concatenation of the input ports and ``y`` of the output ports, in declaration
order; ``d`` is discrete memory, held between the instants its simulator updates it (an FMU
updates it after every accepted step and event).  :class:`BoundSystem` is a system with the
study's values for its parameters; :func:`initial_state` starts a system by its rule.  The
functions derived from a system's (its Jacobian, its xdot alone, its flat SX form) are in
:mod:`.derived`; systems wired by port name into one (:func:`~.connect.connect`) and fed back
through memory (:func:`~.connect.memory_loop`) in :mod:`.connect`.

Functions are built lazily (``build`` is called at most once, and only when asked for), so
code that needs a system's ports and parameters (the FMU variable tables, the co-simulation
columns) costs no symbolic work, and a warm cache skips the symbolic build altogether.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .signals import Port, Signal, pose_port, vector_port  # noqa: F401  (the systems' vocabulary)

FUNCTION_NAMES = ("dynamics",)
ARGUMENTS = ("t", "x", "u", "p", "d")


def _slices(ports) -> dict[str, slice]:
    out, k = {}, 0
    for port in ports:
        out[port.name] = slice(k, k + port.size)
        k += port.size
    return out


class FunctionTable(dict):
    """A system's functions by name, some built only when first looked up: ``later`` maps a name to
    its builder, and ``fallback()`` gives a table to look up what neither holds (a compiled library's
    functions first, the symbolic ones behind them).  A run on a compiled loop so never builds the
    symbolic loop, and a method that needs no Jacobian never builds one."""

    def __init__(
        self,
        functions: dict | None = None,
        later: dict[str, Callable[[], ca.Function]] | None = None,
        fallback: Callable[[], dict] | None = None,
    ):
        super().__init__(functions or {})
        self._later = dict(later or {})
        self._fallback = fallback

    def __missing__(self, key: str) -> ca.Function:
        if key in self._later:
            self[key] = self._later.pop(key)()
            return self[key]
        if self._fallback is not None and key in self._fallback():
            self[key] = self._fallback()[key]
            return self[key]
        raise KeyError(key)

    def __contains__(self, key: object) -> bool:
        return (
            dict.__contains__(self, key)
            or key in self._later
            or (self._fallback is not None and key in self._fallback())
        )

    def get(self, key, default=None):
        return self[key] if key in self else default


#: ``evaluate(x, d) -> y``: a system's output vector at trial states and memory (numbers, or
#: CasADi expressions such as calls of an FMU's core), as an initial rule reads it
Evaluate = Callable[[object, object], object]


@dataclass(frozen=True)
class InitialRule:
    """How a system starts: ``rule(t, p, evaluate) -> (x0, d0)`` (see :func:`initial_state`).

    The rule works on numbers and CasADi expressions alike (the engine evaluates it numerically,
    an FMU's ``init`` symbolically).  ``reads_outputs``: whether it reads the system's outputs (a
    controller's observer starts from the measured fast variable; a plant at rest does not), so
    that :func:`connect` starts the parts that do not first and the others from their inputs.
    """

    rule: Callable[[object, object, Evaluate], tuple]
    reads_outputs: bool = True


@dataclass
class System:
    """A dynamical system with named ports (see the module docstring).

    ``key`` identifies the structure (not the numbers): two systems with the same key
    have the same functions, so a compiled build serves both.  A composite (:func:`connect`)
    keeps its ``parts`` and ``wires``.
    """

    name: str
    states: tuple[Signal, ...]
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    parameters: tuple[Signal, ...]
    key: dict
    build: Callable[[], dict[str, ca.Function]]
    feedthrough: bool = True  # whether y depends on u (False for a plant whose outputs are states)
    memory: tuple[Signal, ...] = ()
    initial: InitialRule | None = None  # None: states and memory start at zero
    parts: dict[str, System] | None = None
    wires: dict[str, str] | None = None
    #: the functions as single SX functions for code generation, when ``build`` gives other forms
    #: (see :func:`flat_functions`); built only when asked for
    build_flat: Callable[[], dict[str, ca.Function]] | None = None
    _functions: FunctionTable | None = field(default=None, repr=False)

    # --- layout ------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_inputs(self) -> int:
        return sum(p.size for p in self.inputs)

    @property
    def n_outputs(self) -> int:
        return sum(p.size for p in self.outputs)

    @property
    def n_parameters(self) -> int:
        return len(self.parameters)

    @property
    def n_memory(self) -> int:
        return len(self.memory)

    def input_slice(self, name: str) -> slice:
        return lookup(_slices(self.inputs), name, self.name, "input")

    def output_slice(self, name: str) -> slice:
        return lookup(_slices(self.outputs), name, self.name, "output")

    def input_port(self, name: str) -> Port:
        return lookup({p.name: p for p in self.inputs}, name, self.name, "input")

    @property
    def output_names(self) -> list[str]:
        return [p.name for p in self.outputs]

    @property
    def input_names(self) -> list[str]:
        return [p.name for p in self.inputs]

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

    @property
    def parameter_names(self) -> list[str]:
        return [s.name for s in self.parameters]

    def parameter_index(self, name: str) -> int:
        """The position of parameter ``name`` in the parameter vector."""
        names = self.parameter_names
        if name not in names:
            raise KeyError(f"system {self.name} has no parameter {name!r}")
        return names.index(name)

    @property
    def typical_sizes(self) -> np.ndarray:
        """Typical magnitude of each state (atol_i = atol_scale * typical_i, SPEC 8)."""
        return np.array([s.typical for s in self.states])

    def digest(self) -> str:
        """Hash of the structure key (the compiled cache's key, with the package's source hash)."""
        text = json.dumps({"name": self.name, "key": self.key}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    # --- functions ---------------------------------------------------------
    @property
    def functions(self) -> FunctionTable:
        """The symbolic functions (built on first use)."""
        if self._functions is None:
            built = self.build()
            self._functions = built if isinstance(built, FunctionTable) else FunctionTable(built)
            missing = set(FUNCTION_NAMES) - set(self._functions)
            if missing:
                raise ValueError(f"system {self.name}: build() gave no {sorted(missing)}")
        return self._functions

    def split_outputs(self, y) -> dict[str, np.ndarray]:
        """Output vector(s) -> {port: array}; ``y`` is (n_outputs,) or (n_outputs, n_samples)."""
        y = np.asarray(y)
        return {name: y[sl] for name, sl in _slices(self.outputs).items()}


def lookup(table: dict, name: str, system: str, what: str):
    if name not in table:
        raise KeyError(f"system {system} has no {what} port {name!r}; it has {sorted(table)}")
    return table[name]


def system_symbols(system: System, kind=ca.MX) -> tuple:
    """Symbols (t, x, u, p, d) of the common signature."""
    return (
        kind.sym("t"),
        kind.sym("x", system.n_states),
        kind.sym("u", system.n_inputs),
        kind.sym("p", system.n_parameters),
        kind.sym("d", system.n_memory),
    )


def make_system_functions(
    name: str, symbols: tuple, xdot, y, d_next=None, feedthrough: bool = True
) -> dict[str, ca.Function]:
    """``dynamics``, without feedthrough ``outputs(t, x, p, d)`` and, with memory, ``update``, from
    expressions of ``symbols`` = (t, x, u, p, d).  SX expressions get common-subexpression elimination."""
    t, x, u, p, d = symbols
    opts = {"cse": True} if isinstance(xdot, ca.SX) else {}
    out = {
        "dynamics": ca.Function(f"{name}_dynamics", [t, x, u, p, d], [xdot, y], list(ARGUMENTS), ["xdot", "y"], opts)
    }
    if not feedthrough:
        if ca.depends_on(y, u):
            raise ValueError(f"system {name}: outputs depend on the inputs, so it has feedthrough")
        out["outputs"] = ca.Function(f"{name}_outputs", [t, x, p, d], [y], ["t", "x", "p", "d"], ["y"], opts)
    if d.numel():
        out["update"] = ca.Function(f"{name}_update", [t, x, u, p, d], [d_next], list(ARGUMENTS), ["d_next"], opts)
    return out


# --- starting ---------------------------------------------------------------------------------------
def zeros_like(like, n: int):
    return type(like).zeros(n) if isinstance(like, (ca.SX, ca.MX, ca.DM)) else ca.DM.zeros(n)


def initial_state(system: System, t, p, evaluate: Evaluate) -> tuple:
    """(x0, d0) of ``system`` at time ``t`` with parameters ``p`` (numbers or CasADi expressions):
    its :class:`InitialRule`, or zeros.  ``evaluate(x, d)`` gives the system's outputs at trial
    states (with its inputs as the caller has them)."""
    if isinstance(p, np.ndarray):
        p = ca.DM(p)
    if system.initial is None:
        return zeros_like(p, system.n_states), zeros_like(p, system.n_memory)
    x0, d0 = system.initial.rule(t, p, evaluate)
    return x0, d0


def numeric_initial_state(
    system: System, t: float, params, dynamics: ca.Function | None = None, inputs=None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`initial_state` in numbers: the outputs from ``dynamics`` (default: the system's) with
    ``inputs`` (default: zeros) held."""
    dyn = dynamics or system.functions["dynamics"]
    u = np.zeros(system.n_inputs) if inputs is None else np.asarray(inputs, float)
    p = np.asarray(params, float)
    x0, d0 = initial_state(system, t, p, lambda x, d: dyn(t, x, u, p, d)[1])
    return np.array(x0, float).ravel(), np.array(d0, float).ravel()


# --- a system with numbers ----------------------------------------------------------------------------
@dataclass(frozen=True)
class BoundSystem:
    """A system with the study's values for its parameters (in the order of ``system.parameters``)."""

    system: System
    values: np.ndarray

    def __post_init__(self) -> None:
        values = np.asarray(self.values, float)
        if values.shape != (self.system.n_parameters,):
            raise ValueError(
                f"system {self.system.name}: {values.shape} parameter values for {self.system.n_parameters} parameters"
            )
        object.__setattr__(self, "values", values)

    def input_vector(self, **inputs) -> np.ndarray:
        """The input vector ``u`` from values by port name (missing ports zero)."""
        s = self.system
        unknown = set(inputs) - set(s.input_names)
        if unknown:
            raise KeyError(f"system {s.name} has no input port {sorted(unknown)[0]!r}; it has {s.input_names}")
        pieces = [np.broadcast_to(np.asarray(inputs.get(p.name, 0.0), float), (p.size,)) for p in s.inputs]
        return np.concatenate(pieces) if pieces else np.zeros(0)

    def evaluate(self, t: float, x=None, d=None, **inputs) -> dict[str, np.ndarray]:
        """Numeric outputs by port at one instant, the inputs given by port name (missing ones
        zero), and ``xdot``."""
        s = self.system
        u = self.input_vector(**inputs)
        x = np.zeros(s.n_states) if x is None else np.asarray(x, float)
        d = np.zeros(s.n_memory) if d is None else np.asarray(d, float)
        xdot, y = s.functions["dynamics"](t, x, u, self.values, d)
        out = {k: v.ravel() for k, v in s.split_outputs(np.array(y).ravel()).items()}
        out["xdot"] = np.array(xdot).ravel()
        return out

    def initial_state(self, t: float = 0.0, **inputs) -> tuple[np.ndarray, np.ndarray]:
        """(x0, d0) by the system's initial rule, with its inputs given by port name."""
        return numeric_initial_state(self.system, t, self.values, inputs=self.input_vector(**inputs))
