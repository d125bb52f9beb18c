"""Systems with named, unit-carrying ports: x' = f(t, x, u, p), y = g(t, x, u, p).

A :class:`System` is the one place where a model's facts live: the names, units,
descriptions and typical sizes of its states, the names of its input and output
ports, the layout of its parameter vector and the study's values for it.  Its
CasADi functions share one signature, in the spirit of python-control's I/O
systems and Drake's declared ports::

    dynamics(t, x, u, p) -> (xdot, y)
    outputs(t, x, p) -> y                  (systems without feedthrough only)

``u`` is the concatenation of the input ports and ``y`` of the output ports, in
declaration order.  :func:`jacobian_function` gives (A, B, C, D) for chosen output
ports by AD.  :func:`connect` wires systems by port name into one system whose
``state_jacobian`` (A, B) is assembled from the parts' Jacobians by the chain rule.

Functions are built lazily (``build`` is called at most once, and only if the
compiled cache of :mod:`~pm3rrr.study.systems.cache` has no valid entry for the
system's ``key``), so a warm cache skips the symbolic build altogether.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from .cache import cached_parts

FUNCTION_NAMES = ("dynamics",)


@dataclass(frozen=True)
class Signal:
    """One scalar: a state, an entry of a port, or a parameter (SI unit; '1' = dimensionless)."""

    name: str
    unit: str = "1"
    description: str = ""
    typical: float = 1.0  # typical magnitude: atol scale of states, FMU nominal
    minimum: float = -math.inf
    maximum: float = math.inf


@dataclass(frozen=True)
class Port:
    """A named vector of signals (an input or an output of a system)."""

    name: str
    signals: tuple[Signal, ...]

    @property
    def size(self) -> int:
        return len(self.signals)


def vector_port(name: str, unit: str, description: str, count: int = 3, **kwargs) -> Port:
    """A port ``name`` with entries ``name[1..count]``; ``{i}`` in the description is the index."""
    return Port(name, tuple(Signal(f"{name}[{i}]", unit, description.format(i=i), **kwargs)
                            for i in range(1, count + 1)))


def pose_port(name: str, description: str) -> Port:
    """A planar pose port: ``name_x`` [m], ``name_y`` [m], ``name_phi`` [rad]."""
    return Port(name, tuple(Signal(f"{name}_{axis}", unit, f"{description}, {axis}")
                            for axis, unit in (("x", "m"), ("y", "m"), ("phi", "rad"))))


def _slices(ports) -> dict[str, slice]:
    out, k = {}, 0
    for port in ports:
        out[port.name] = slice(k, k + port.size)
        k += port.size
    return out


@dataclass
class System:
    """A dynamical system with named ports (see the module docstring).

    ``key`` identifies the structure (not the numbers): two systems with the same key
    have the same functions, so a compiled build serves both.
    """

    name: str
    states: tuple[Signal, ...]
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    parameters: tuple[Signal, ...]
    key: dict
    build: Callable[[], dict[str, ca.Function]]
    feedthrough: bool = True  # whether y depends on u (False for a plant whose outputs are states)
    _functions: dict | None = field(default=None, repr=False)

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

    def input_slice(self, name: str) -> slice:
        return _lookup(_slices(self.inputs), name, self.name, "input")

    def output_slice(self, name: str) -> slice:
        return _lookup(_slices(self.outputs), name, self.name, "output")

    @property
    def output_names(self) -> list[str]:
        return [p.name for p in self.outputs]

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.states)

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
    def functions(self) -> dict[str, ca.Function]:
        """The symbolic functions (built on first use)."""
        if self._functions is None:
            self._functions = self.build()
            missing = set(FUNCTION_NAMES) - set(self._functions)
            if missing:
                raise ValueError(f"system {self.name}: build() gave no {sorted(missing)}")
        return self._functions

    def split_outputs(self, y) -> dict[str, np.ndarray]:
        """Output vector(s) -> {port: array}; ``y`` is (n_outputs,) or (n_outputs, n_samples)."""
        y = np.asarray(y)
        return {name: y[sl] for name, sl in _slices(self.outputs).items()}


def _lookup(table: dict, name: str, system: str, what: str):
    if name not in table:
        raise KeyError(f"system {system} has no {what} port {name!r}; it has {sorted(table)}")
    return table[name]


def system_symbols(system: System, kind=ca.MX) -> tuple:
    """Symbols (t, x, u, p) of the common signature."""
    return (kind.sym("t"), kind.sym("x", system.n_states), kind.sym("u", system.n_inputs),
            kind.sym("p", system.n_parameters))


def make_system_functions(name: str, symbols: tuple, xdot, y, feedthrough: bool = True) -> dict[str, ca.Function]:
    """``dynamics`` and, without feedthrough, ``outputs(t, x, p)``, from expressions of ``symbols``
    = (t, x, u, p).  SX expressions get common-subexpression elimination."""
    t, x, u, p = symbols
    opts = {"cse": True} if isinstance(xdot, ca.SX) else {}
    out = {"dynamics": ca.Function(f"{name}_dynamics", [t, x, u, p], [xdot, y], ["t", "x", "u", "p"],
                                   ["xdot", "y"], opts)}
    if not feedthrough:
        if ca.depends_on(y, u):
            raise ValueError(f"system {name}: outputs depend on the inputs, so it has feedthrough")
        out["outputs"] = ca.Function(f"{name}_outputs", [t, x, p], [y], ["t", "x", "p"], ["y"], opts)
    return out


def jacobian_function(system: System, outputs: tuple[str, ...] | None = None) -> ca.Function:
    """(t, x, u, p) -> (A = dxdot/dx, B = dxdot/du, C = dy/dx, D = dy/du), C and D for the named
    output ports only (default: all), by AD of ``dynamics`` (SX for SX systems); cached in the
    process and, for SX systems (whose Jacobians serialise compactly), on disk."""
    outputs = tuple(system.output_names) if outputs is None else tuple(outputs)
    cache = system.__dict__.setdefault("_jacobians", {})
    if outputs not in cache:
        if system.functions["dynamics"].is_a("SXFunction"):
            cache[outputs] = cached_parts(f"jacobian_{system.name}", {"key": system.key, "outputs": outputs},
                                          lambda: {"jacobian": _build_jacobian(system, outputs)})["jacobian"]
        else:
            cache[outputs] = _build_jacobian(system, outputs)
    return cache[outputs]


def _build_jacobian(system: System, outputs: tuple[str, ...]) -> ca.Function:
    dyn = system.functions["dynamics"]
    kind = ca.SX if dyn.is_a("SXFunction") else ca.MX
    t, x, _, p = system_symbols(system, kind)
    ports = [kind.sym(port.name, port.size) for port in system.inputs]
    u = ca.vertcat(*ports) if ports else kind.zeros(0, 1)
    xdot, y = dyn.call([t, x, u, p], True, False)  # inlined, so AD sees the parts a seed reaches
    rows = [y[system.output_slice(name)] for name in outputs]
    e = ca.vertcat(xdot, *rows)
    # one AD sweep per column group (the states, then each input port), all rows at once: CasADi
    # skips a called part whose seeds are all zero, so an expensive part is swept only for the
    # columns that reach it (an MX controller's slow part: theta and theta_dot, 6 directions, where
    # one sweep over all columns would carry 12)
    groups = [x, *ports]
    jac = ca.horzcat(*[ca.densify(ca.jacobian(e, g)) for g in groups if g.numel()]) if e.numel() else \
        kind.zeros(0, x.numel() + u.numel())
    n_x, n_xdot = system.n_states, xdot.numel()
    inner = ca.Function(f"{dyn.name()}_jac_groups", [t, x, *ports, p],
                        [jac[:n_xdot, :n_x], jac[:n_xdot, n_x:], jac[n_xdot:, :n_x], jac[n_xdot:, n_x:]],
                        {"cse": True} if kind is ca.SX else {})
    t2, x2, u2, p2 = system_symbols(system, kind)
    pieces = [u2[system.input_slice(port.name)] for port in system.inputs]
    return ca.Function(f"{dyn.name()}_jac_{len(outputs)}", [t2, x2, u2, p2], inner(t2, x2, *pieces, p2),
                       ["t", "x", "u", "p"], ["A", "B", "C", "D"])


def _restricted(system: System, key, make):
    cache = system.__dict__.setdefault("_restricted", {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def xdot_function(system: System, functions: dict | None = None) -> ca.Function:
    """(t, x, u, p) -> xdot alone (an SX system's other outputs are pruned away)."""
    dyn = (functions or system.functions)["dynamics"]

    def make():
        sym = dyn.sx_in() if dyn.is_a("SXFunction") else dyn.mx_in()
        return ca.Function(f"{dyn.name()}_xdot", sym, [dyn.call(sym)[0]], dyn.name_in(), ["xdot"])
    return _restricted(system, ("xdot", dyn.name()), make)


def output_function(system: System, ports: tuple[str, ...], functions: dict | None = None) -> ca.Function:
    """(t, x, p) -> the named output ports, concatenated (systems without feedthrough)."""
    out = (functions or system.functions)["outputs"]

    def make():
        sym = out.sx_in() if out.is_a("SXFunction") else out.mx_in()
        y = out.call(sym)[0]
        rows = [y[system.output_slice(port)] for port in ports]
        return ca.Function(f"{out.name()}_{len(ports)}", sym, [ca.vertcat(*rows) if rows else ca.DM(0, 1)],
                           out.name_in(), ["y"])
    return _restricted(system, ("outputs", out.name(), ports), make)


def _scatter(system: System, ports: tuple[str, ...], values) -> ca.MX:
    """Full-size output vector with ``values`` (the named ports, concatenated) in place, zeros elsewhere."""
    pieces, k = [], 0
    for port in system.outputs:
        if port.name in ports:
            pieces.append(values[k:k + port.size])
            k += port.size
        else:
            pieces.append(ca.MX.zeros(port.size))
    return ca.vertcat(*pieces)


# --- composition ----------------------------------------------------------------------------------
def connect(name: str, systems: dict[str, System], wires: dict[str, str]) -> System:
    """Wire ``systems`` by port name into one system.

    ``wires`` maps ``"part.input"`` to ``"part.output"``.  Inputs left unwired become the
    composite's inputs (named ``part.input``); every output is a composite output
    (``part.output``).  States and parameters are concatenated in the order of ``systems``.
    Parts are evaluated in an order where each wired input's source is known; a cycle of
    direct feedthrough is an algebraic loop and is refused.

    The composite's ``state_jacobian`` (A, B) is the chain rule over the parts' Jacobians, each
    part's C and D only for its wired outputs:
    du_i/dX = sum over wires of dy_src/dX, dy_i/dX = C_i E_i + D_i du_i/dX,
    dxdot_i/dX = A_i E_i + B_i du_i/dX (E_i selects part i's states).
    """
    for dst, src in wires.items():
        dpart, dport = dst.split(".", 1)
        spart, sport = src.split(".", 1)
        systems[dpart].input_slice(dport)
        systems[spart].output_slice(sport)
    order = _evaluation_order(systems, wires)
    external = [(part, port) for part, s in systems.items() for port in s.inputs
                if f"{part}.{port.name}" not in wires]
    states = tuple(Signal(f"{part}.{s.name}", s.unit, s.description, s.typical, s.minimum, s.maximum)
                   for part, sys in systems.items() for s in sys.states)
    params = tuple(Signal(f"{part}.{s.name}", s.unit, s.description, s.typical, s.minimum, s.maximum)
                   for part, sys in systems.items() for s in sys.parameters)
    inputs = tuple(Port(f"{part}.{port.name}", port.signals) for part, port in external)
    outputs = tuple(Port(f"{part}.{port.name}", port.signals)
                    for part, sys in systems.items() for port in sys.outputs)
    key = {"parts": {part: {"name": s.name, "key": s.key} for part, s in systems.items()}, "wires": wires}

    sizes = (len(states), len(params), sum(p.size for _, p in external))

    def build() -> dict[str, ca.Function]:
        return _compose(name, {q: s.functions for q, s in systems.items()}, systems, wires, order, external, *sizes)

    return System(name, states, inputs, outputs, params, key, build)


def _evaluation_order(systems: dict[str, System], wires: dict[str, str]) -> list[str]:
    """Parts in an order where every feedthrough part comes after the sources it reads."""
    needs = {part: {src.split(".", 1)[0] for dst, src in wires.items() if dst.split(".", 1)[0] == part}
             for part in systems}
    order: list[str] = []
    pending = list(systems)
    while pending:
        ready = [p for p in pending if not systems[p].feedthrough or needs[p] <= set(order)]
        if not ready:
            raise ValueError(f"algebraic loop through the feedthrough parts {pending}")
        order.append(ready[0])
        pending.remove(ready[0])
    return order


def _compose(name, functions, systems, wires, order, external, n_x, n_p, n_u) -> dict[str, ca.Function]:
    t, x, u, p = ca.MX.sym("t"), ca.MX.sym("x", n_x), ca.MX.sym("u", n_u), ca.MX.sym("p", n_p)
    x_of, p_of, sel_of, k_x, k_p = {}, {}, {}, 0, 0
    for part, s in systems.items():
        x_of[part], p_of[part] = x[k_x:k_x + s.n_states], p[k_p:k_p + s.n_parameters]
        e = np.zeros((s.n_states, n_x))
        e[:, k_x:k_x + s.n_states] = np.eye(s.n_states)
        sel_of[part] = ca.DM(e)
        k_x, k_p = k_x + s.n_states, k_p + s.n_parameters
    ext_of, k_u = {}, 0
    for part, port in external:
        ext_of[(part, port.name)] = (k_u, port.size)
        k_u += port.size

    def inputs_of(part, signals):
        """Input vector of ``part`` from the sources' entries of ``signals`` (values or derivatives)."""
        pieces = []
        for port in systems[part].inputs:
            src = wires.get(f"{part}.{port.name}")
            if src is None:
                pieces.append(signals["external"](*ext_of[(part, port.name)]))
            else:
                spart, sport = src.split(".", 1)
                pieces.append(signals[spart][systems[spart].output_slice(sport), :])
        return ca.vertcat(*pieces) if pieces else signals["empty"]

    wired = {part: tuple(dict.fromkeys(src.split(".", 1)[1] for src in wires.values()
                                       if src.split(".", 1)[0] == part)) for part in systems}

    def evaluate(only_wired: bool):
        """Phase 1, values: outputs in evaluation order (a part without feedthrough needs no inputs).
        ``only_wired``: the outputs of parts without feedthrough only where wired, and each part's
        xdot alone (the solver's right-hand side needs no ground-truth outputs)."""
        y_of, u_of, xdot_of = {"external": lambda k, n: u[k:k + n], "empty": ca.MX.zeros(0, 1)}, {}, {}
        for part in order:
            sys_ = systems[part]
            if sys_.feedthrough:
                u_of[part] = inputs_of(part, y_of)
                xdot_of[part], y_of[part] = functions[part]["dynamics"](t, x_of[part], u_of[part], p_of[part])
            elif only_wired:
                y_of[part] = _scatter(sys_, wired[part],
                                      output_function(sys_, wired[part], functions[part])(t, x_of[part], p_of[part]))
            else:
                y_of[part] = functions[part]["outputs"](t, x_of[part], p_of[part])
        for part in order:
            if part not in u_of:
                u_of[part] = inputs_of(part, y_of)
                if only_wired:
                    xdot_of[part] = xdot_function(systems[part], functions[part])(t, x_of[part], u_of[part],
                                                                                   p_of[part])
                else:
                    xdot_of[part], _ = functions[part]["dynamics"](t, x_of[part], u_of[part], p_of[part])
        return y_of, u_of, xdot_of

    names = ["t", "x", "u", "p"]
    parts = list(systems)
    y_of, u_of, xdot_of = evaluate(only_wired=False)
    xdot, y = ca.vertcat(*[xdot_of[q] for q in parts]), ca.vertcat(*[y_of[q] for q in parts])
    dynamics = ca.Function(f"{name}_dynamics", [t, x, u, p], [xdot, y], names, ["xdot", "y"])
    _, _, xdot_wired = evaluate(only_wired=True)
    derivative = ca.Function(f"{name}_derivative", [t, x, u, p], [ca.vertcat(*[xdot_wired[q] for q in parts])],
                             names, ["xdot"])

    # phase 2, derivatives by the chain rule, in the same order
    jac_of = {part: jacobian_function(systems[part], wired[part])(t, x_of[part], u_of[part], p_of[part])
              for part in order}
    dx_of = {"external": lambda k, n: ca.MX.zeros(n, n_x), "empty": ca.MX.zeros(0, n_x)}
    du_of = {"external": lambda k, n: ca.MX(ca.DM(np.eye(n_u)[k:k + n, :])), "empty": ca.MX.zeros(0, n_u)}
    for part in order:  # derivatives of the wired outputs, scattered into full-size output rows
        s, (_, _, c, d) = systems[part], jac_of[part]
        if s.feedthrough:
            c = c @ sel_of[part] + d @ inputs_of(part, dx_of)
            d = d @ inputs_of(part, du_of)
        else:
            c, d = c @ sel_of[part], ca.MX.zeros(c.shape[0], n_u)
        scatter = np.zeros((s.n_outputs, c.shape[0]))
        k = 0
        for port in wired[part]:
            sl = s.output_slice(port)
            scatter[sl, k:k + sl.stop - sl.start] = np.eye(sl.stop - sl.start)
            k += sl.stop - sl.start
        dx_of[part], du_of[part] = ca.DM(scatter) @ c, ca.DM(scatter) @ d
    a_blocks, b_blocks = [], []
    for part in systems:
        a, b, _, _ = jac_of[part]
        a_blocks.append(a @ sel_of[part] + b @ inputs_of(part, dx_of))
        b_blocks.append(b @ inputs_of(part, du_of))

    return {
        "dynamics": dynamics,
        "derivative": derivative,
        "state_jacobian": ca.Function(f"{name}_state_jacobian", [t, x, u, p],
                                      [ca.vertcat(*a_blocks), ca.vertcat(*b_blocks)], names, ["A", "B"]),
    }
