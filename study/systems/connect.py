"""Systems wired into one: :func:`connect` by port name, :func:`memory_loop` through memory.

:func:`connect` wires systems by port name into one system whose ``state_jacobian`` (A, B) is
assembled from the parts' Jacobians by the chain rule; :func:`memory_loop` feeds an output back
to an input through memory (Simulink's Memory block); :func:`connect_bound` does the same for
systems with their values.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .derived import flat_functions, jacobian_function, output_function, xdot_function
from .system import (
    ARGUMENTS,
    BoundSystem,
    FunctionTable,
    InitialRule,
    System,
    initial_state,
    lookup,
    system_symbols,
    zeros_like,
)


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
        lookup(systems, dpart, name, "part")
        lookup(systems, spart, name, "part")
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
    composite.build_flat = lambda: _compose_flat(composite)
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
    functions: Mapping[str, Mapping],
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


def _compose(composite: System, order: list[str]) -> FunctionTable:
    """``dynamics`` (and ``update``) of the composite; its ``derivative`` (the solver's xdot) and
    ``state_jacobian`` are built at their first lookup (a compiled run, or a compile, needs neither)."""
    systems, _ = _composition(composite)
    functions = {q: s.functions for q, s in systems.items()}
    args = system_symbols(composite, ca.MX)
    parts = list(systems)
    y_of, _, xdot_of, d_next = _evaluate_parts(composite, order, functions, args, ca.MX)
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
    later = {
        "derivative": lambda: _compose_derivative(composite, order),
        "state_jacobian": lambda: _compose_jacobian(composite, order),
    }
    return FunctionTable(out, later)


def _compose_derivative(composite: System, order: list[str]) -> ca.Function:
    """xdot alone, reading only the outputs that are wired (the solver's right-hand side)."""
    systems, _ = _composition(composite)
    functions = {q: s.functions for q, s in systems.items()}
    args = system_symbols(composite, ca.MX)
    _, _, xdot_wired, _ = _evaluate_parts(composite, order, functions, args, ca.MX, only_wired=True)
    return ca.Function(
        f"{composite.name}_derivative",
        list(args),
        [ca.vertcat(*[xdot_wired[q] for q in systems])],
        list(ARGUMENTS),
        ["xdot"],
    )


def _compose_jacobian(composite: System, order: list[str]) -> ca.Function:
    """(A, B) of the composite by the chain rule over its parts' Jacobians (see :func:`connect`)."""
    systems, wires = _composition(composite)
    functions = {q: s.functions for q, s in systems.items()}
    args = system_symbols(composite, ca.MX)
    t, x, u, p, d = args
    n_x, n_u = composite.n_states, composite.n_inputs
    lay = _layout(composite)
    names = list(ARGUMENTS)
    _, u_of, _, _ = _evaluate_parts(composite, order, functions, args, ca.MX)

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
    return ca.Function(
        f"{composite.name}_state_jacobian",
        list(args),
        [ca.vertcat(*a_blocks), ca.vertcat(*b_blocks)],
        names,
        ["A", "B"],
    )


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
        x_of = {q: zeros_like(p, s.n_states) for q, s in systems.items()}
        d_of = {q: zeros_like(p, s.n_memory) for q, s in systems.items()}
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
        zeros_x, d_inner = zeros_like(p, system.n_states), zeros_like(p, n_inner)
        d_loop = ca.vertcat(*[p[k] for k in start_index])
        for _ in range(settle_iterations):
            d_loop = evaluate(zeros_x, ca.vertcat(d_inner, d_loop))[out_slice]
        x0, d_inner0 = initial_state(system, t, p, lambda x, di: evaluate(x, ca.vertcat(di, d_loop)))
        return x0, ca.vertcat(d_inner0, d_loop)

    wrapped.initial = InitialRule(rule, reads_outputs=True)
    return wrapped


def connect_bound(name: str, parts: dict[str, BoundSystem], wires: dict[str, str]) -> BoundSystem:
    """:func:`connect` of the parts' systems, with their values concatenated the same way."""
    system = connect(name, {q: b.system for q, b in parts.items()}, wires)
    return BoundSystem(system, np.concatenate([b.values for b in parts.values()]) if parts else np.zeros(0))
