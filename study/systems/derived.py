"""Functions derived from a system's own: its Jacobian by automatic differentiation, its xdot
alone, chosen output ports, and its functions as single SX functions for code generation.

Each is built once per system and kept on it (the Jacobians of SX systems also on disk, in the
function cache).
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca

from .cache import cached_parts
from .system import ARGUMENTS, System, system_symbols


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


def xdot_function(system: System, functions: Mapping | None = None) -> ca.Function:
    """(t, x, u, p, d) -> xdot alone (an SX system's other outputs are pruned away)."""
    dyn = (functions or system.functions)["dynamics"]

    def make():
        sym = dyn.sx_in() if dyn.is_a("SXFunction") else dyn.mx_in()
        return ca.Function(f"{dyn.name()}_xdot", sym, [dyn.call(sym)[0]], dyn.name_in(), ["xdot"])

    return _restricted(system, ("xdot", dyn.name()), make)


def output_function(system: System, ports: tuple[str, ...], functions: Mapping | None = None) -> ca.Function:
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
    would turn into NaN derivatives; a composite's: its parts' flat functions wired as the
    composite wires them), else its functions (SX as they are, MX expanded)."""

    def make():
        if system.build_flat is not None:
            return system.build_flat()
        fns = system.functions
        flat = {key: fns[key] for key in ("dynamics", "update") if key in fns}
        for key, fn in list(flat.items()):
            if not fn.is_a("SXFunction"):
                flat[key] = fn.expand(fn.name(), {"cse": True})
        return flat

    return _restricted(system, ("flat",), make)
