"""ModelStructure dependencies and the directional-derivative function of an FMU, from CasADi.

The dependencies are the structural sparsity of the generated functions (``Function.sparsity_jac``),
so they are true to the code the FMU runs:

* outputs and derivatives: the knowns of Event / Continuous-Time Mode and communication points, i.e.
  inputs and continuous states (the discrete memory -- a Newton start value -- is no known in FMI 2.0);
  a sampled FMU's outputs also depend, at its instants only (``dependenciesKind="discrete"``), on
  what its update reads (a board's outputs on its inputs: set them before reading the outputs);
* initial unknowns (outputs, states, derivatives at initialization): inputs and parameters with
  ``initial="exact"``, through ``init`` composed with ``outputs``.

``dirder`` is the forward-mode derivative of ``outputs`` (y, xdot) along seeds in x and u, which the
glue serves as ``fmi2GetDirectionalDerivative``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .definition import FmuDefinition, standard_symbols

DIRDER = "dirder"


def provides_directional_derivative(defn: FmuDefinition) -> bool:
    """Every pm3rrr FMU serves fmi2GetDirectionalDerivative (a definition may opt out via ``extra``)."""
    return bool(defn.extra.get("directional_derivative", True))


def ode_affine_in_states(defn: FmuDefinition) -> bool:
    """Whether xdot is affine in x with a Jacobian that depends on the parameters only (the
    controllers' observers): the FMU's Radau then solves its linear stage equations in one
    iteration and keeps the factored matrix while the step and the parameters stay.  Decided on the
    Jacobian's expression (an AD Jacobian, not written as an expression, counts as not affine)."""
    jac = defn.functions.get("ode_jac")
    if jac is None or not jac.is_a("SXFunction"):
        return False
    symbols = jac.sx_in()
    dxdot_dx = jac.call(symbols)[0]
    return not any(ca.depends_on(dxdot_dx, symbols[i]) for i, name in enumerate(jac.name_in()) if name != "p")


def _symbols(defn: FmuDefinition) -> tuple:
    return standard_symbols((len(defn.states), len(defn.inputs), len(defn.parameters), len(defn.memory)), ca.MX)


def directional_derivative_function(defn: FmuDefinition, prefix: str) -> ca.Function:
    """(t, x, u, p, d, dx, du) -> (dy, dxdot): d(y, xdot)/d(x, u) applied to the seeds (dx, du)."""
    f = defn.functions["outputs"]
    mx = _symbols(defn)
    y, xdot = f(*mx)
    dx, du = ca.MX.sym("dx", len(defn.states)), ca.MX.sym("du", len(defn.inputs))
    zeros = [ca.MX.zeros(s.sparsity()) for s in mx]
    dy, dxdot = f.forward(1)(*mx, y, xdot, zeros[0], dx, du, zeros[3], zeros[4])
    return ca.Function(
        f"{prefix}{DIRDER}", [*mx, dx, du], [dy, dxdot], ["t", "x", "u", "p", "d", "dx", "du"], ["dy", "dxdot"]
    )


@dataclass
class Dependencies:
    """1-based ModelStructure indices each unknown depends on (value reference + 1)."""

    outputs: list[list[int]]
    derivatives: list[list[int]]
    initial: dict[int, list[int]]  # index of the initial unknown -> its dependencies
    #: the kind of each output dependency ("dependent", or "discrete": at the sample instants only);
    #: None: all "dependent" (continuous-time FMUs write no kinds)
    output_kinds: list[list[str]] | None = None


def _rows(sp: ca.Sparsity) -> list[list[int]]:
    """Column indices of the nonzeros of every row of a Jacobian sparsity."""
    rows: list[list[int]] = [[] for _ in range(sp.size1())]
    for r, c in zip(sp.get_triplet()[0], sp.get_triplet()[1]):
        rows[r].append(c)
    return [sorted(set(r)) for r in rows]


def dependencies(defn: FmuDefinition) -> Dependencies:
    lay = defn.layout()
    f = defn.functions["outputs"]
    x_idx = [lay["states"] + k + 1 for k in range(len(defn.states))]
    u_idx = [lay["inputs"] + k + 1 for k in range(len(defn.inputs))]
    n_model = len(defn.parameters)
    p_idx = [lay["parameters"] + k + 1 for k in range(n_model)]

    def combine(out: int, blocks) -> list[list[int]]:
        rows: list[list[int]] | None = None
        for arg, idx in blocks:
            part = [[idx[c] for c in r] for r in _rows(f.sparsity_jac(arg, out))]
            rows = part if rows is None else [a + b for a, b in zip(rows, part)]
        return [sorted(r) for r in rows or []]

    outputs = combine(0, ((1, x_idx), (2, u_idx)))
    derivatives = combine(1, ((1, x_idx), (2, u_idx)))
    output_kinds = None
    if defn.sampled:  # through the update at an instant: y(t, x, u, p, update(t, x, u, p, d))
        mx = _symbols(defn)
        held = ca.Function("held", list(mx), [f(mx[0], mx[1], mx[2], mx[3], defn.functions["update"](*mx))[0]])
        at_instant = [list(r) for r in outputs]
        for arg, idx in ((1, x_idx), (2, u_idx)):
            for k, r in enumerate(_rows(held.sparsity_jac(arg, 0))):
                at_instant[k] = sorted(set(at_instant[k]) | {idx[c] for c in r})
        output_kinds = [
            ["dependent" if i in set(cont) else "discrete" for i in row] for cont, row in zip(outputs, at_instant)
        ]
        outputs = at_instant

    # initialization: x0, d0 from init(p, u), then (y, xdot) from outputs at (x0, u, p, d0)
    mx = _symbols(defn)
    x0, d0 = defn.functions["init"](*mx)
    y0, xdot0 = f(mx[0], x0, mx[2], mx[3], d0)
    g = ca.Function("initial_unknowns", list(mx), [y0, x0, xdot0])
    initial: dict[int, list[int]] = {}
    firsts = (lay["outputs"], lay["states"], lay["derivatives"])
    for out, first in enumerate(firsts):
        rows_u = _rows(g.sparsity_jac(2, out))
        rows_p = _rows(g.sparsity_jac(3, out))
        for k, (ru, rp) in enumerate(zip(rows_u, rows_p)):
            initial[first + k + 1] = sorted([u_idx[c] for c in ru] + [p_idx[c] for c in rp if c < n_model])
    return Dependencies(outputs, derivatives, initial, output_kinds)
