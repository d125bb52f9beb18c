"""What an FMU contains, independent of how it is written out: variables and model functions.

An :class:`FmuDefinition` is built from the study (``plant_fmu``, ``controller_fmu``) and consumed
by the code generator, the modelDescription writer and the checks.  Its five CasADi functions share
one signature, which is what the C glue (``fmu/c/fmi2_glue.c``) calls::

    (t[1], x[n_states], u[n_inputs], p[n_model_parameters], d[n_memory]) ->
        ode: xdot | ode_jac: dxdot/dx (dense) | outputs: (y, xdot) | update: d_next | init: (x0, d0)

``d`` is discrete memory.  A continuous-time FMU updates it at every accepted step or event (the
Newton start of the rigid forward kinematics); a sampled FMU (``sample_period_parameter``: a
controller on a board, its closed loop) only at the sample instants k T, T the value of that
parameter (docs/fmu.md, "Sampled FMUs").  Value references follow :meth:`FmuDefinition.layout`:
parameters (model parameters, then the solver's ``cs_max_substep_s`` and ``cs_max_substeps``),
inputs, outputs, states, derivatives, memory.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca

from pm3rrr.study.systems.signals import Signal
from pm3rrr.study.systems.units import UNITS

FUNCTION_NAMES = ("ode", "ode_jac", "outputs", "update", "init")
OPTIONAL_FUNCTIONS = ("outputs_dot",)  # dy/dt along xdot: fmi2GetRealOutputDerivatives (order 1)
MAX_SUBSTEP_NAME = "cs_max_substep_s"
MAX_SUBSTEPS_NAME = "cs_max_substeps"
#: default limit of the internal sub-steps of one fmi2DoStep (the importer may raise it)
DEFAULT_MAX_SUBSTEPS = 1e6


@dataclass(frozen=True)
class Variable:
    """One scalar FMU variable (SI unit string as in the modelDescription, '' = dimensionless)."""

    name: str
    description: str
    unit: str = ""
    start: float | None = None
    minimum: float = -math.inf
    maximum: float = math.inf
    tunable: bool = False  # parameters only: may change after initialization
    nominal: float = 1.0  # states only: typical size (integrator scaling, fmi2GetNominals...)


@dataclass
class FmuDefinition:
    """Variables, functions and metadata of one FMU."""

    identifier: str  # modelIdentifier: C identifier, file names
    model_name: str
    description: str
    parameters: list[Variable]  # passed to the functions as p, in order
    inputs: list[Variable]
    outputs: list[Variable]
    states: list[Variable]
    memory: list[Variable]
    functions: dict[str, ca.Function]
    max_substep_s: float  # default of the Co-Simulation sub-step bound
    stop_time_s: float
    step_size_s: float  # DefaultExperiment stepSize (a communication step that works well)
    tolerance: float = 1e-6
    extra: dict = field(default_factory=dict)  # anything the checks want to know (not written out)
    #: the fixed parameter that holds the sample period T [s] of a sampled system: the memory is
    #: updated at the instants k T only (None: a continuous-time FMU, memory updated at every step)
    sample_period_parameter: str | None = None

    def __post_init__(self) -> None:
        missing = set(FUNCTION_NAMES) - set(self.functions)  # (a ``core`` they call may be there too)
        if missing:
            raise ValueError(f"FMU {self.identifier}: missing functions {sorted(missing)}")
        sizes = [1, len(self.states), len(self.inputs), len(self.parameters), len(self.memory)]
        for name in self.function_names():
            fn = self.functions[name]
            got = [fn.size1_in(i) * fn.size2_in(i) for i in range(fn.n_in())]
            if got != sizes:
                raise ValueError(
                    f"FMU {self.identifier}: function {name} takes inputs of sizes {got}, "
                    f"expected {sizes} (t, x, u, p, d)"
                )
        names = [v.name for v in self.all_parameters() + self.inputs + self.outputs + self.states + self.memory]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"FMU {self.identifier}: repeated variable names {sorted(dup)}")
        if self.sample_period_parameter is not None:
            period = next((v for v in self.parameters if v.name == self.sample_period_parameter), None)
            if period is None or period.tunable or not (period.start or 0.0) > 0.0 or not self.memory:
                raise ValueError(
                    f"FMU {self.identifier}: sample_period_parameter {self.sample_period_parameter!r} must name a "
                    "fixed model parameter with a positive start value of a system with memory"
                )

    @property
    def sampled(self) -> bool:
        """Whether the memory changes at the sample instants only (a board)."""
        return self.sample_period_parameter is not None

    @property
    def sample_period_s(self) -> float | None:
        """The sample period T [s]: the start value of the sample-period parameter (None: continuous)."""
        if self.sample_period_parameter is None:
            return None
        return float(self.parameters[self.parameter_names().index(self.sample_period_parameter)].start or 0.0)

    def parameter_names(self) -> list[str]:
        return [v.name for v in self.parameters]

    def function_names(self) -> list[str]:
        return list(FUNCTION_NAMES) + [n for n in OPTIONAL_FUNCTIONS if n in self.functions]

    @property
    def has_output_derivatives(self) -> bool:
        return "outputs_dot" in self.functions

    def solver_parameter(self) -> Variable:
        return Variable(
            MAX_SUBSTEP_NAME,
            "Co-Simulation: largest internal Radau IIA sub-step; each doStep uses ceil(step / this) equal sub-steps",
            "s",
            self.max_substep_s,
            1e-9,
            1.0,
            tunable=True,
        )

    def substep_limit_parameter(self) -> Variable:
        return Variable(
            MAX_SUBSTEPS_NAME,
            "Co-Simulation: most internal sub-steps one fmi2DoStep may take; a "
            "longer communication step is refused with fmi2Error (raise this, or cs_max_substep_s)",
            "1",
            DEFAULT_MAX_SUBSTEPS,
            1.0,
            1e12,
            tunable=True,
        )

    def all_parameters(self) -> list[Variable]:
        """Model parameters, then the solver parameters (value references 0 ...)."""
        return [*self.parameters, self.solver_parameter(), self.substep_limit_parameter()]

    def layout(self) -> dict[str, int]:
        """First value reference of each block, and the total count."""
        out, vr = {}, 0
        for block, n in (
            ("parameters", len(self.all_parameters())),
            ("inputs", len(self.inputs)),
            ("outputs", len(self.outputs)),
            ("states", len(self.states)),
            ("derivatives", len(self.states)),
            ("memory", len(self.memory)),
        ):
            out[block] = vr
            vr += n
        out["total"] = vr
        return out

    def value_reference(self, name: str) -> int:
        """The value reference of a variable by name (derivatives: ``der(<state>)``)."""
        lay = self.layout()
        blocks = [
            ("parameters", self.all_parameters()),
            ("inputs", self.inputs),
            ("outputs", self.outputs),
            ("states", self.states),
            ("derivatives", [Variable(f"der({s.name})", "") for s in self.states]),
            ("memory", self.memory),
        ]
        for block, variables in blocks:
            for k, v in enumerate(variables):
                if v.name == name:
                    return lay[block] + k
        raise KeyError(f"FMU {self.identifier} has no variable {name!r}")


def c_identifier(name: str) -> str:
    """A variant name as a C identifier / modelIdentifier (other characters become '_')."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return ident if ident[:1].isalpha() else f"c_{ident}"


def signal_variable(signal: Signal, name: str | None = None, note: str = "", **kwargs) -> Variable:
    """The FMU variable of a system's signal (a state or a port entry): its name (or ``name``), unit
    and description (+ ``note``).  A unit FMI 2.0 cannot write (a fractional exponent: the
    observer's X_f2) becomes dimensionless with the unit named in the description."""
    unit, text = signal.unit, signal.description + note
    if unit not in UNITS:
        unit, text = "", f"{text} (unit {signal.unit}; written as 1: FMI 2.0 units have integer exponents)"
    return Variable(name or signal.name, text, unit, **kwargs)


def standard_symbols(sizes: tuple[int, int, int, int], kind=ca.SX) -> tuple:
    """Symbols t, x, u, p, d of the common signature, for sizes (n_x, n_u, n_p, n_d)."""
    n_x, n_u, n_p, n_d = sizes
    return kind.sym("t"), kind.sym("x", n_x), kind.sym("u", n_u), kind.sym("p", n_p), kind.sym("d", n_d)


def cse_function(name: str, inputs: list, outputs: list, in_names: list[str], out_names: list[str]) -> ca.Function:
    """An SX function with common-subexpression elimination (much smaller generated C)."""
    return ca.Function(name, inputs, outputs, in_names, out_names, {"cse": True})


InitialState = Callable[[ca.Function, ca.SX, ca.SX, ca.SX, ca.SX, ca.SX], tuple[ca.SX, ca.SX]]


#: the model functions that are outputs of the core, by the core's output names (the code generator
#: writes these as calls of the core, and :func:`make_functions` builds them the same way)
CORE_SELECTIONS = {"ode": ("xdot",), "outputs": ("y", "xdot"), "update": ("d_next",), "outputs_dot": ("ydot",)}
CORE = "core"  # key of the core in a definition's ``functions`` (not an FMU function itself)


#: a model's own Jacobian expression d xdot/dx is used when one directional derivative of xdot along
#: x needs at most this share of the core's instructions (a controller's observer: 54 of the control
#: law's 40,000, as xdot is affine in x); larger ones (the plant's, twice its core; a closed loop's)
#: are columns of the directional derivative, which the code generator writes without a second
#: copy of the model
JACOBIAN_EXPRESSION_SHARE = 0.1


def make_functions(
    prefix: str,
    symbols: tuple,
    xdot: ca.SX,
    y: ca.SX,
    d_next: ca.SX,
    initial: InitialState,
    output_derivatives: bool = False,
) -> dict[str, ca.Function]:
    """The model functions of the common signature from SX expressions of ``symbols`` (t, x, u, p, d).

    The expensive part is one SX function ``<prefix>core`` -> (xdot, y, d_next); ``ode``, ``outputs``
    and ``update`` select its outputs (:data:`CORE_SELECTIONS`), so the generated C holds it once.
    ``initial`` builds (x0, d0) from ``core`` and SX symbols (t, x, u, p, d): it may call ``core``
    (the controller evaluates its fast variable at t0), and those calls stay calls.  ``ode_jac`` is
    dxdot/dx: the expression by AD of ``xdot`` when its derivative is small beside the core
    (:data:`JACOBIAN_EXPRESSION_SHARE`; the generated C writes it as is), else AD of the core
    (which it computes column by column from the directional derivative).  With
    ``output_derivatives`` the core also returns dy/dt = dy/dx xdot + dy/dt|explicit (inputs held)
    and ``outputs_dot`` serves it.
    """
    names = ["t", "x", "u", "p", "d"]
    t, x = symbols[0], symbols[1]
    extra = [ca.jtimes(y, x, xdot) + ca.jacobian(y, t)] if output_derivatives else []
    out_names = ["xdot", "y", "d_next", *(["ydot"] if extra else [])]
    core = cse_function(f"{prefix}{CORE}", list(symbols), [xdot, y, d_next, *extra], names, out_names)
    mx = standard_symbols(tuple(s.numel() for s in symbols[1:]), ca.MX)
    core_out = dict(zip(out_names, core(*mx)))
    seed = ca.SX.sym("seed", x.numel())
    along = cse_function(
        f"{prefix}xdot_along", [*symbols, seed], [ca.jtimes(xdot, x, seed)], [*names, "seed"], ["xdot_along"]
    )
    if along.n_instructions() <= JACOBIAN_EXPRESSION_SHARE * core.n_instructions():
        ode_jac = cse_function(
            f"{prefix}ode_jac", list(symbols), [ca.densify(ca.jacobian(xdot, x))], names, ["dxdot_dx"]
        )
    else:
        ode_jac = ca.Function(
            f"{prefix}ode_jac", list(mx), [ca.densify(ca.jacobian(core_out["xdot"], mx[1]))], names, ["dxdot_dx"]
        )
    # init calls the core (the controllers evaluate their fast variable at t0): an SX function
    # whose calls stay calls, so its C is a few lines calling the core's, not a second copy
    sx = standard_symbols(tuple(s.numel() for s in symbols[1:]), ca.SX)
    called_core = ca.Function(core.name(), sx, core(*sx), names, out_names, {"never_inline": True})
    x0, d0 = initial(called_core, *sx)
    selected = {
        key: ca.Function(f"{prefix}{key}", list(mx), [core_out[o] for o in outs], names, list(outs))
        for key, outs in CORE_SELECTIONS.items()
        if all(o in core_out for o in outs)
    }
    return {
        **selected,
        CORE: core,
        "ode_jac": ode_jac,
        "init": ca.Function(f"{prefix}init", list(sx), [x0, d0], names, ["x0", "d0"]),
    }
