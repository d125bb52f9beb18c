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
updates it after every accepted step and event).  :func:`connect` wires systems by port name
into one system whose ``state_jacobian`` (A, B) is assembled from the parts' Jacobians by the
chain rule; :func:`memory_loop` feeds an output back to an input through memory (Simulink's
Memory block); :class:`BoundSystem` is a system with the study's values for its parameters.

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

from .cache import cached_parts
from .signals import Port, Signal, pose_port, vector_port  # noqa: F401  (the systems' vocabulary)

FUNCTION_NAMES = ("dynamics",)
ARGUMENTS = ("t", "x", "u", "p", "d")


def _slices(ports) -> dict[str, slice]:
    out, k = {}, 0
    for port in ports:
        out[port.name] = slice(k, k + port.size)
        k += port.size
    return out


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

    @property
    def n_memory(self) -> int:
        return len(self.memory)

    def input_slice(self, name: str) -> slice:
        return _lookup(_slices(self.inputs), name, self.name, "input")

    def output_slice(self, name: str) -> slice:
        return _lookup(_slices(self.outputs), name, self.name, "output")

    def input_port(self, name: str) -> Port:
        return _lookup({p.name: p for p in self.inputs}, name, self.name, "input")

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


def jacobian_function(system: System, outputs: tuple[str, ...] | None = None) -> ca.Function:
    """(t, x, u, p, d) -> (A = dxdot/dx, B = dxdot/du, C = dy/dx, D = dy/du), C and D for the named
    output ports only (default: all), by AD of ``dynamics`` (SX for SX systems); cached in the
    process and, for SX systems (whose Jacobians serialise compactly), on disk."""
    outputs = tuple(system.output_names) if outputs is None else tuple(outputs)
    cache = system.__dict__.setdefault("_jacobians", {})
    if outputs not in cache:
        if system.functions["dynamics"].is_a("SXFunction"):
            cache[outputs] = cached_parts(
                f"jacobian_{system.name}",
                {"key": system.key, "outputs": outputs},
                lambda: {"jacobian": _build_jacobian(system, outputs)},
            )["jacobian"]
        else:
            cache[outputs] = _build_jacobian(system, outputs)
    return cache[outputs]


def _build_jacobian(system: System, outputs: tuple[str, ...]) -> ca.Function:
    dyn = system.functions["dynamics"]
    kind = ca.SX if dyn.is_a("SXFunction") else ca.MX
    t, x, _, p, d = system_symbols(system, kind)
    ports = [kind.sym(port.name, port.size) for port in system.inputs]
    u = ca.vertcat(*ports) if ports else kind.zeros(0, 1)
    xdot, y = dyn.call([t, x, u, p, d], True, False)  # inlined, so AD sees the parts a seed reaches
    rows = [y[system.output_slice(name)] for name in outputs]
    e = ca.vertcat(xdot, *rows)
    # one AD sweep per column group (the states, then each input port), all rows at once: CasADi
    # skips a called part whose seeds are all zero, so an expensive part is swept only for the
    # columns that reach it (an MX controller's slow part: theta and theta_dot, 6 directions, where
    # one sweep over all columns would carry 12)
    groups = [x, *ports]
    jac = (
        ca.horzcat(*[ca.densify(ca.jacobian(e, g)) for g in groups if g.numel()])
        if e.numel()
        else kind.zeros(0, x.numel() + u.numel())
    )
    n_x, n_xdot = system.n_states, xdot.numel()
    inner = ca.Function(
        f"{dyn.name()}_jac_groups",
        [t, x, *ports, p, d],
        [jac[:n_xdot, :n_x], jac[:n_xdot, n_x:], jac[n_xdot:, :n_x], jac[n_xdot:, n_x:]],
        {"cse": True} if kind is ca.SX else {},
    )
    t2, x2, u2, p2, d2 = system_symbols(system, kind)
    pieces = [u2[system.input_slice(port.name)] for port in system.inputs]
    return ca.Function(
        f"{dyn.name()}_jac_{len(outputs)}",
        [t2, x2, u2, p2, d2],
        inner(t2, x2, *pieces, p2, d2),
        list(ARGUMENTS),
        ["A", "B", "C", "D"],
    )


def _restricted(system: System, key, make):
    cache = system.__dict__.setdefault("_restricted", {})
    if key not in cache:
        cache[key] = make()
    return cache[key]


def xdot_function(system: System, functions: dict | None = None) -> ca.Function:
    """(t, x, u, p, d) -> xdot alone (an SX system's other outputs are pruned away)."""
    dyn = (functions or system.functions)["dynamics"]

    def make():
        sym = dyn.sx_in() if dyn.is_a("SXFunction") else dyn.mx_in()
        return ca.Function(f"{dyn.name()}_xdot", sym, [dyn.call(sym)[0]], dyn.name_in(), ["xdot"])

    return _restricted(system, ("xdot", dyn.name()), make)


def output_function(system: System, ports: tuple[str, ...], functions: dict | None = None) -> ca.Function:
    """(t, x, p, d) -> the named output ports, concatenated (systems without feedthrough)."""
    out = (functions or system.functions)["outputs"]

    def make():
        sym = out.sx_in() if out.is_a("SXFunction") else out.mx_in()
        y = out.call(sym)[0]
        rows = [y[system.output_slice(port)] for port in ports]
        return ca.Function(
            f"{out.name()}_{len(ports)}", sym, [ca.vertcat(*rows) if rows else ca.DM(0, 1)], out.name_in(), ["y"]
        )

    return _restricted(system, ("outputs", out.name(), ports), make)


def flat_functions(system: System) -> dict[str, ca.Function]:
    """``dynamics`` (and ``update``) as single SX functions without derivative stops, for code
    generation and SX differentiation (an FMU's C code): a system's ``build_flat`` if it has one
    (the controllers' MX graphs stop derivatives through their Newton start, which an expansion
    would turn into NaN derivatives), a composite's parts' flat functions wired as the composite
    wires them, else its functions (SX as they are, MX expanded)."""

    def make():
        if system.build_flat is not None:
            return system.build_flat()
        if system.parts is not None:
            return _compose_flat(system)
        fns = system.functions
        flat = {key: fns[key] for key in ("dynamics", "update") if key in fns}
        for key, fn in list(flat.items()):
            if not fn.is_a("SXFunction"):
                flat[key] = fn.expand(fn.name(), {"cse": True})
        return flat

    return _restricted(system, ("flat",), make)


# --- starting ---------------------------------------------------------------------------------------
def _zeros(like, n: int):
    return type(like).zeros(n) if isinstance(like, (ca.SX, ca.MX, ca.DM)) else ca.DM.zeros(n)


def initial_state(system: System, t, p, evaluate: Evaluate) -> tuple:
    """(x0, d0) of ``system`` at time ``t`` with parameters ``p`` (numbers or CasADi expressions):
    its :class:`InitialRule`, or zeros.  ``evaluate(x, d)`` gives the system's outputs at trial
    states (with its inputs as the caller has them)."""
    if isinstance(p, np.ndarray):
        p = ca.DM(p)
    if system.initial is None:
        return _zeros(p, system.n_states), _zeros(p, system.n_memory)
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


# --- composition ----------------------------------------------------------------------------------
def connect(name: str, systems: dict[str, System], wires: dict[str, str]) -> System:
    """Wire ``systems`` by port name into one system.

    ``wires`` maps ``"part.input"`` to ``"part.output"``.  Inputs left unwired become the
    composite's inputs (named ``part.input``); every output is a composite output
    (``part.output``; its signals ``part.<signal>``).  States, memory and parameters are
    concatenated in the order of ``systems`` (named ``part.<name>``).  Parts are evaluated in an
    order where each wired input's source is known; a cycle of direct feedthrough is an algebraic
    loop and is refused.  The composite starts its parts in that order too, those whose rule
    reads no outputs first.

    The composite's ``state_jacobian`` (A, B) is the chain rule over the parts' Jacobians, each
    part's C and D only for its wired outputs:
    du_i/dX = sum over wires of dy_src/dX, dy_i/dX = C_i E_i + D_i du_i/dX,
    dxdot_i/dX = A_i E_i + B_i du_i/dX (E_i selects part i's states).
    """
    for dst, src in wires.items():
        dpart, dport = dst.split(".", 1)
        spart, sport = src.split(".", 1)
        _lookup(systems, dpart, name, "part")
        _lookup(systems, spart, name, "part")
        systems[dpart].input_slice(dport)
        systems[spart].output_slice(sport)
    order = _evaluation_order(systems, wires)
    external = [
        port.prefixed(part) for part, s in systems.items() for port in s.inputs if f"{part}.{port.name}" not in wires
    ]

    def renamed(part, signals):
        return tuple(s.renamed(f"{part}.{s.name}") for s in signals)

    states = tuple(s for part, sys_ in systems.items() for s in renamed(part, sys_.states))
    memory = tuple(s for part, sys_ in systems.items() for s in renamed(part, sys_.memory))
    params = tuple(s for part, sys_ in systems.items() for s in renamed(part, sys_.parameters))
    inputs = tuple(external)
    outputs = tuple(port.prefixed(part) for part, sys_ in systems.items() for port in sys_.outputs)
    key = {"parts": {part: {"name": s.name, "key": s.key} for part, s in systems.items()}, "wires": wires}
    composite = System(
        name, states, inputs, outputs, params, key, lambda: {}, memory=memory, parts=dict(systems), wires=dict(wires)
    )
    composite.build = lambda: _compose(composite, order)
    composite.initial = InitialRule(
        _composite_rule(composite, order),
        reads_outputs=any(s.initial is not None and s.initial.reads_outputs for s in systems.values()),
    )
    return composite


def _evaluation_order(systems: dict[str, System], wires: dict[str, str]) -> list[str]:
    """Parts in an order where every feedthrough part comes after the sources it reads."""
    needs = {
        part: {src.split(".", 1)[0] for dst, src in wires.items() if dst.split(".", 1)[0] == part} for part in systems
    }
    order: list[str] = []
    pending = list(systems)
    while pending:
        ready = [p for p in pending if not systems[p].feedthrough or needs[p] <= set(order)]
        if not ready:
            raise ValueError(f"algebraic loop through the feedthrough parts {pending}")
        order.append(ready[0])
        pending.remove(ready[0])
    return order


@dataclass
class _Layout:
    """Where each part's states, memory, parameters and outputs sit in the composite's vectors."""

    x: dict[str, slice]
    d: dict[str, slice]
    p: dict[str, slice]
    y: dict[str, slice]
    u: dict[tuple[str, str], slice]


def _composition(composite: System) -> tuple[dict[str, System], dict[str, str]]:
    """The parts and wires of a composite (a system made by :func:`connect`)."""
    if composite.parts is None or composite.wires is None:
        raise ValueError(f"system {composite.name} is not a composite of parts")
    return composite.parts, composite.wires


def _layout(composite: System) -> _Layout:
    parts, _ = _composition(composite)
    out = _Layout({}, {}, {}, {}, {})
    kx = kd = kp = ky = 0
    for part, s in parts.items():
        out.x[part], out.d[part] = slice(kx, kx + s.n_states), slice(kd, kd + s.n_memory)
        out.p[part], out.y[part] = slice(kp, kp + s.n_parameters), slice(ky, ky + s.n_outputs)
        kx, kd, kp, ky = kx + s.n_states, kd + s.n_memory, kp + s.n_parameters, ky + s.n_outputs
    ku = 0
    for port in composite.inputs:
        part, name = port.name.split(".", 1)
        out.u[(part, name)] = slice(ku, ku + port.size)
        ku += port.size
    return out


def _scatter(system: System, ports: tuple[str, ...], values, kind) -> object:
    """Full-size output vector with ``values`` (the named ports, concatenated) in place, zeros elsewhere."""
    pieces, k = [], 0
    for port in system.outputs:
        if port.name in ports:
            pieces.append(values[k : k + port.size])
            k += port.size
        else:
            pieces.append(kind.zeros(port.size))
    return ca.vertcat(*pieces)


def _wired_outputs(composite: System) -> dict[str, tuple[str, ...]]:
    parts, wires = _composition(composite)
    return {
        part: tuple(dict.fromkeys(src.split(".", 1)[1] for src in wires.values() if src.split(".", 1)[0] == part))
        for part in parts
    }


def _evaluate_parts(
    composite: System,
    order: list[str],
    functions: dict[str, dict],
    args: tuple,
    kind,
    only_wired: bool = False,
):
    """Values of every part in evaluation order: outputs (a part without feedthrough needs no
    inputs), inputs, xdot and memory updates.  ``only_wired``: the outputs of parts without
    feedthrough only where wired, and each part's xdot alone (the solver's right-hand side needs no
    ground-truth outputs)."""
    t, x, u, p, d = args
    (systems, wires), lay = _composition(composite), _layout(composite)
    wired = _wired_outputs(composite)
    y_of: dict = {}
    u_of: dict = {}
    xdot_of: dict = {}
    d_next: dict = {}

    def inputs_of(part, signals):
        pieces = []
        for port in systems[part].inputs:
            src = wires.get(f"{part}.{port.name}")
            if src is None:
                pieces.append(u[lay.u[(part, port.name)]])
            else:
                spart, sport = src.split(".", 1)
                pieces.append(signals[spart][systems[spart].output_slice(sport)])
        return ca.vertcat(*pieces) if pieces else kind.zeros(0, 1)

    def part_args(part):
        return t, x[lay.x[part]], p[lay.p[part]], d[lay.d[part]]

    for part in order:
        s, (tq, xq, pq, dq) = systems[part], part_args(part)
        if s.feedthrough:
            u_of[part] = inputs_of(part, y_of)
            xdot_of[part], y_of[part] = functions[part]["dynamics"](tq, xq, u_of[part], pq, dq)
        elif only_wired:
            y_of[part] = _scatter(
                s, wired[part], output_function(s, wired[part], functions[part])(tq, xq, pq, dq), kind
            )
        else:
            y_of[part] = (
                functions[part]["outputs"](tq, xq, pq, dq)
                if "outputs" in functions[part]
                else functions[part]["dynamics"](tq, xq, kind.zeros(s.n_inputs), pq, dq)[1]
            )
    for part in order:
        s, (tq, xq, pq, dq) = systems[part], part_args(part)
        if part not in u_of:
            u_of[part] = inputs_of(part, y_of)
            if only_wired:
                xdot_of[part] = xdot_function(s, functions[part])(tq, xq, u_of[part], pq, dq)
            else:
                xdot_of[part], _ = functions[part]["dynamics"](tq, xq, u_of[part], pq, dq)
        if s.n_memory:
            d_next[part] = functions[part]["update"](tq, xq, u_of[part], pq, dq)
    return y_of, u_of, xdot_of, d_next


def _compose(composite: System, order: list[str]) -> dict[str, ca.Function]:
    systems, wires = _composition(composite)
    functions = {q: s.functions for q, s in systems.items()}
    args = system_symbols(composite, ca.MX)
    t, x, u, p, d = args
    n_x, n_u = composite.n_states, composite.n_inputs
    lay = _layout(composite)
    parts = list(systems)
    y_of, u_of, xdot_of, d_next = _evaluate_parts(composite, order, functions, args, ca.MX)
    xdot, y = ca.vertcat(*[xdot_of[q] for q in parts]), ca.vertcat(*[y_of[q] for q in parts])
    names = list(ARGUMENTS)
    out = {"dynamics": ca.Function(f"{composite.name}_dynamics", list(args), [xdot, y], names, ["xdot", "y"])}
    if composite.n_memory:
        out["update"] = ca.Function(
            f"{composite.name}_update",
            list(args),
            [ca.vertcat(*[d_next[q] for q in parts if q in d_next])],
            names,
            ["d_next"],
        )
    _, _, xdot_wired, _ = _evaluate_parts(composite, order, functions, args, ca.MX, only_wired=True)
    out["derivative"] = ca.Function(
        f"{composite.name}_derivative", list(args), [ca.vertcat(*[xdot_wired[q] for q in parts])], names, ["xdot"]
    )

    # derivatives by the chain rule, in the same order
    wired = _wired_outputs(composite)
    sel_of = {}
    for part, s in systems.items():
        e = np.zeros((s.n_states, n_x))
        e[:, lay.x[part]] = np.eye(s.n_states)
        sel_of[part] = ca.DM(e)
    jac_of = {
        part: jacobian_function(systems[part], wired[part])(
            t, x[lay.x[part]], u_of[part], p[lay.p[part]], d[lay.d[part]]
        )
        for part in order
    }
    ext = lay.u

    def chained(part, signals, zero_width, external_block):
        pieces = []
        for port in systems[part].inputs:
            src = wires.get(f"{part}.{port.name}")
            if src is None:
                pieces.append(external_block(ext[(part, port.name)], port.size))
            else:
                spart, sport = src.split(".", 1)
                pieces.append(signals[spart][systems[spart].output_slice(sport), :])
        return ca.vertcat(*pieces) if pieces else ca.MX.zeros(0, zero_width)

    eye_u = np.eye(n_u)
    dx_of: dict = {}
    du_of: dict = {}
    for part in order:  # derivatives of the wired outputs, scattered into full-size output rows
        s, (_, _, c, dd) = systems[part], jac_of[part]
        if s.feedthrough:
            c = c @ sel_of[part] + dd @ chained(part, dx_of, n_x, lambda sl, n: ca.MX.zeros(n, n_x))
            dd = dd @ chained(part, du_of, n_u, lambda sl, n: ca.MX(ca.DM(eye_u[sl, :])))
        else:
            c, dd = c @ sel_of[part], ca.MX.zeros(c.shape[0], n_u)
        scatter = np.zeros((s.n_outputs, c.shape[0]))
        k = 0
        for port in wired[part]:
            sl = s.output_slice(port)
            scatter[sl, k : k + sl.stop - sl.start] = np.eye(sl.stop - sl.start)
            k += sl.stop - sl.start
        dx_of[part], du_of[part] = ca.DM(scatter) @ c, ca.DM(scatter) @ dd
    a_blocks, b_blocks = [], []
    for part in systems:
        a, b, _, _ = jac_of[part]
        a_blocks.append(a @ sel_of[part] + b @ chained(part, dx_of, n_x, lambda sl, n: ca.MX.zeros(n, n_x)))
        b_blocks.append(b @ chained(part, du_of, n_u, lambda sl, n: ca.MX(ca.DM(eye_u[sl, :]))))
    out["state_jacobian"] = ca.Function(
        f"{composite.name}_state_jacobian",
        list(args),
        [ca.vertcat(*a_blocks), ca.vertcat(*b_blocks)],
        names,
        ["A", "B"],
    )
    return out


def _compose_flat(composite: System) -> dict[str, ca.Function]:
    """The composite's dynamics (and update) as one SX function of its parts' flat functions."""
    systems, wires = _composition(composite)
    order = _evaluation_order(systems, wires)
    functions = {q: flat_functions(s) for q, s in systems.items()}  # no "outputs": read by dynamics
    args = system_symbols(composite, ca.SX)
    y_of, _, xdot_of, d_next = _evaluate_parts(composite, order, functions, args, ca.SX)
    parts = list(systems)
    xdot, y = ca.vertcat(*[xdot_of[q] for q in parts]), ca.vertcat(*[y_of[q] for q in parts])
    out = {
        "dynamics": ca.Function(
            f"{composite.name}_flat_dynamics", list(args), [xdot, y], list(ARGUMENTS), ["xdot", "y"], {"cse": True}
        )
    }
    if composite.n_memory:
        out["update"] = ca.Function(
            f"{composite.name}_flat_update",
            list(args),
            [ca.vertcat(*[d_next[q] for q in parts if q in d_next])],
            list(ARGUMENTS),
            ["d_next"],
            {"cse": True},
        )
    return out


def _composite_rule(composite: System, order: list[str]):
    (systems, _), lay = _composition(composite), _layout(composite)
    first = [q for q, rule in ((q, systems[q].initial) for q in order) if rule is None or not rule.reads_outputs]
    start_order = first + [q for q in order if q not in first]

    def rule(t, p, evaluate):
        x_of = {q: _zeros(p, s.n_states) for q, s in systems.items()}
        d_of = {q: _zeros(p, s.n_memory) for q, s in systems.items()}
        for part in start_order:

            def part_outputs(xq, dq, part=part):
                x = ca.vertcat(*[xq if q == part else x_of[q] for q in systems])
                d = ca.vertcat(*[dq if q == part else d_of[q] for q in systems])
                return evaluate(x, d)[lay.y[part]]

            x_of[part], d_of[part] = initial_state(systems[part], t, p[lay.p[part]], part_outputs)
        return ca.vertcat(*x_of.values()), ca.vertcat(*d_of.values())

    return rule


def inputs_with(system: System, input: str, others, value):
    """``system``'s input vector with port ``input`` set to ``value`` and its other ports, in their
    order, from ``others`` (the input vector without that port): how a port fed from elsewhere (the
    loop's memory) is put back in its place."""
    pieces, k = [], 0
    for p in system.inputs:
        if p.name == input:
            pieces.append(value)
        else:
            pieces.append(others[k : k + p.size])
            k += p.size
    return ca.vertcat(*pieces)


def memory_loop(
    system: System, input: str, output: str, start: tuple[str, ...], settle_iterations: int = 2, name: str | None = None
) -> System:
    """``system`` with its input port ``input`` fed from its output port ``output`` through memory
    (a unit delay of one update, like Simulink's Memory block): the memory holds the output of the
    last update and the input reads it.  This is how a controller on its own keeps the Newton start
    of its rigid forward kinematics (in the closed loop the plant's pose gives it).

    The memory starts at the parameters named in ``start`` and settles by ``settle_iterations``
    evaluations of the output (the states at zero) before the system's own initial rule runs.
    """
    port, out_slice = system.input_port(input), system.output_slice(output)
    if port.size != out_slice.stop - out_slice.start:
        raise ValueError(f"system {system.name}: input {input} ({port.size}) and output {output} differ in size")
    start_index = [system.parameter_index(n) for n in start]
    if len(start_index) != port.size:
        raise ValueError(f"memory_loop of {system.name}: {len(start)} start parameters for a port of {port.size}")
    kept = tuple(p for p in system.inputs if p.name != input)
    n_inner = system.n_memory
    memory = system.memory + port.signals

    def full_inputs(u, d):
        return inputs_with(system, input, u, d[n_inner:])

    def wrap(fns: dict, kind) -> dict[str, ca.Function]:
        t, x, u, p, d = (
            kind.sym("t"),
            kind.sym("x", system.n_states),
            kind.sym("u", system.n_inputs - port.size),
            kind.sym("p", system.n_parameters),
            kind.sym("d", len(memory)),
        )
        xdot, y = fns["dynamics"](t, x, full_inputs(u, d), p, d[:n_inner])
        d_next = y[out_slice]
        if n_inner:
            d_next = ca.vertcat(fns["update"](t, x, full_inputs(u, d), p, d[:n_inner]), d_next)
        opts = {"cse": True} if kind is ca.SX else {}
        label = name or f"{system.name}_memory"
        return {
            "dynamics": ca.Function(
                f"{label}_dynamics", [t, x, u, p, d], [xdot, y], list(ARGUMENTS), ["xdot", "y"], opts
            ),
            "update": ca.Function(f"{label}_update", [t, x, u, p, d], [d_next], list(ARGUMENTS), ["d_next"], opts),
        }

    wrapped = System(
        name or f"{system.name}_memory",
        system.states,
        kept,
        system.outputs,
        system.parameters,
        {"inner": {"name": system.name, "key": system.key}, "memory_loop": [input, output]},
        lambda: {},
        feedthrough=system.feedthrough,
        memory=memory,
    )
    wrapped.build = lambda: wrap(system.functions, ca.MX)
    wrapped.build_flat = lambda: wrap(flat_functions(system), ca.SX)

    def rule(t, p, evaluate):
        zeros_x, d_inner = _zeros(p, system.n_states), _zeros(p, n_inner)
        d_loop = ca.vertcat(*[p[k] for k in start_index])
        for _ in range(settle_iterations):
            d_loop = evaluate(zeros_x, ca.vertcat(d_inner, d_loop))[out_slice]
        x0, d_inner0 = initial_state(system, t, p, lambda x, di: evaluate(x, ca.vertcat(di, d_loop)))
        return x0, ca.vertcat(d_inner0, d_loop)

    wrapped.initial = InitialRule(rule, reads_outputs=True)
    return wrapped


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


def connect_bound(name: str, parts: dict[str, BoundSystem], wires: dict[str, str]) -> BoundSystem:
    """:func:`connect` of the parts' systems, with their values concatenated the same way."""
    system = connect(name, {q: b.system for q, b in parts.items()}, wires)
    return BoundSystem(system, np.concatenate([b.values for b in parts.values()]) if parts else np.zeros(0))
