"""An FMU definition is the export of a system: its ports, parameters, states and memory become the
FMU's variables, its flat SX functions the model code, its initial rule the FMU's ``init``.

Nothing is sliced by position here: the variables are the system's signals in its declared order
(their names, units, descriptions and bounds, the parameters' variability), and the functions are
the system's own (:func:`~pm3rrr.study.systems.system.flat_functions`), so an FMU computes exactly
what the engine's system computes.
"""

from __future__ import annotations

import casadi as ca

from pm3rrr.study.systems.derived import flat_functions
from pm3rrr.study.systems.signals import Signal
from pm3rrr.study.systems.system import BoundSystem, initial_state

from .definition import FmuDefinition, Variable, make_functions, signal_variable, standard_symbols


def parameter_variable(signal: Signal, value: float) -> Variable:
    """A parameter signal with its study value as the FMU's start value."""
    variable = signal_variable(
        signal,
        start=float(value),
        minimum=signal.minimum,
        maximum=signal.maximum,
        tunable=signal.variability == "tunable",
    )
    return variable


def system_definition(
    bound: BoundSystem,
    *,
    identifier: str,
    model_name: str,
    description: str,
    max_substep_s: float,
    step_size_s: float,
    stop_time_s: float,
    tolerance: float,
    input_starts: dict[str, float] | None = None,
    output_derivatives: bool = False,
    extra: dict | None = None,
    sample_period_parameter: str | None = None,
) -> FmuDefinition:
    """The FMU definition of ``bound`` (its system with the study's parameter values).

    ``input_starts``: start values of inputs by signal name (default 0), so the FMU initialises in
    an importer that reads outputs before it sets inputs.  ``output_derivatives``: serve
    fmi2GetRealOutputDerivatives (order 1; for systems whose outputs depend on states only).
    ``sample_period_parameter``: the system's parameter that holds its sample period (a board):
    the FMU updates its memory at the instants k T only."""
    system = bound.system
    if output_derivatives and system.feedthrough:
        raise ValueError(f"system {system.name} has feedthrough: its output derivatives would need the inputs'")
    flat = flat_functions(system)
    symbols = standard_symbols((system.n_states, system.n_inputs, system.n_parameters, system.n_memory))
    t, x, u, p, d = symbols
    xdot, y = flat["dynamics"](t, x, u, p, d)
    d_next = flat["update"](t, x, u, p, d) if system.n_memory else ca.SX(0, 1)

    def initial(core, t, x, u, p, d):  # the system's own rule, its outputs read through calls of the core
        return initial_state(system, t, p, lambda xs, ds: core(t, xs, u, p, ds)[1])

    functions = make_functions(
        f"pm3_{identifier}_",
        symbols,
        xdot=xdot,
        y=y,
        d_next=d_next,
        initial=initial,
        output_derivatives=output_derivatives,
    )
    starts = input_starts or {}
    unknown = set(starts) - {s.name for port in system.inputs for s in port.signals}
    if unknown:
        raise KeyError(f"system {system.name} has no input {sorted(unknown)[0]!r}")
    return FmuDefinition(
        identifier=identifier,
        model_name=model_name,
        description=description,
        parameters=[parameter_variable(s, v) for s, v in zip(system.parameters, bound.values)],
        inputs=[signal_variable(s, start=starts.get(s.name, 0.0)) for port in system.inputs for s in port.signals],
        outputs=[signal_variable(s) for port in system.outputs for s in port.signals],
        states=[signal_variable(s, nominal=s.typical) for s in system.states],
        memory=[signal_variable(s) for s in system.memory],
        functions=functions,
        max_substep_s=max_substep_s,
        stop_time_s=stop_time_s,
        step_size_s=step_size_s,
        tolerance=tolerance,
        extra=dict(extra or {}),
        sample_period_parameter=sample_period_parameter,
    )
