"""What a firmware module is made of, read off the board system (nothing here restates the board).

A :class:`FirmwareDefinition` holds the module's one SX function and the tables the C is written
from.  The function is the board's controller on the readings,
:func:`~pm3rrr.study.control.board.controller_step`, seen from the firmware::

    (sample_index, encoder_counts[3], adc_codes[3], memory[CONTROLLER_MEMORY], p[firmware parameters])
        -> (memory_next, y)

with the instant t = k T (k the sample index, T the parameter ``board_sample_period_s``), the rigid
FK's Newton start from the module's own memory (the last instant's eta; the trajectory's start
before the first), no true rate (the velocity estimate is from the encoder) and no true curvature
rate (the observer's estimate is used).  ``y`` is the torque command per joint (limited, delayed)
and per motor (through the model's reduction ratio), then the board's samples and the law's parts
at this instant, named like the board's output ports.

The parameters are those of the board system that the controller on the readings reads (not the
simulated board's noise, bias, ADC range or current loop, nor the plant-model numbers the law does
not use): their names, units, bounds and the study's values come from the system.  A variant that cannot
run on a board's readings is refused with the field to change (:func:`check_variant`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from pm3rrr.study.control.board import (
    COMMAND_PORT,
    CONTROLLER_MEMORY,
    HELD_LAW_PORTS,
    READING_PORTS,
    SAMPLE_PORTS,
    board_system,
    controller_step,
)
from pm3rrr.study.control.controller import controller_system
from pm3rrr.study.control.variants import ControllerStructure
from pm3rrr.study.definitions.study import ControllerSpec, Study, StudyError
from pm3rrr.study.systems.signals import Port, Signal, vector_port

REALS = ("double", "float")
#: the largest encoder count and ADC code an int32_t input holds
INT32_MAX = 2**31 - 1
MOTOR_COMMAND_PORT = vector_port(
    "motor_command", "N.m", "torque command of motor {i} at the motor shaft (the command / the reduction ratio)"
)
#: the law's outputs the module reports (xf2_true is the simulation's ground truth: a board has none)
LAW_PORTS = tuple(p for p in HELD_LAW_PORTS if p.name != "xf2_true")
#: the module's outputs in the order of ``y`` (those a variant can compute from readings)
OUTPUT_PORTS: tuple[Port, ...] = (COMMAND_PORT, MOTOR_COMMAND_PORT, *SAMPLE_PORTS, *LAW_PORTS)
#: requirements a firmware adds to a parameter's bounds: the value must exceed this, and why
FIRMWARE_RULES = {
    "board_sample_period_s": (0.0, "the period must be positive"),
    "board_encoder_step_rad": (0.0, "the firmware reads encoder counts: the step must be positive"),
    "board_adc_step_per_m": (0.0, "the firmware reads ADC codes: the step must be positive"),
    "board_velocity_estimate": (0.5, "the firmware estimates the rate from the encoder: 1 or 2"),
}


@dataclass(frozen=True)
class ParameterField:
    """One field of the module's parameter struct: a parameter, or a vector of them (``name[k]``)."""

    name: str  # the C field name (the parameter's name, its index dropped)
    signals: tuple[Signal, ...]
    values: tuple[float, ...]  # the study's
    offset: int  # where its first entry sits in the module's parameter vector

    @property
    def size(self) -> int:
        return len(self.signals)


@dataclass(frozen=True)
class MemoryGroup:
    """A run of memory cells: its C name, offset, size, unit and what it holds."""

    name: str
    offset: int
    units: tuple[str, ...]
    description: str

    @property
    def size(self) -> int:
        return len(self.units)


@dataclass
class FirmwareDefinition:
    """One variant's firmware module (see the module docstring)."""

    variant: str
    prefix: str  # the C identifier every symbol of the module starts with
    real: str  # "double" | "float"
    study: str
    label: str
    kind: str
    discretization: str
    function: ca.Function
    parameters: list[ParameterField]
    memory: list[MemoryGroup]
    outputs: tuple[Port, ...] = OUTPUT_PORTS
    inputs: tuple[Port, ...] = READING_PORTS
    sample_period_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def n_parameters(self) -> int:
        return sum(f.size for f in self.parameters)

    @property
    def n_memory(self) -> int:
        return len(CONTROLLER_MEMORY)

    @property
    def n_outputs(self) -> int:
        return sum(p.size for p in self.outputs)

    def output_offset(self, name: str) -> int:
        k = 0
        for port in self.outputs:
            if port.name == name:
                return k
            k += port.size
        raise KeyError(name)

    def memory_offset(self, name: str) -> int:
        return next(g.offset for g in self.memory if g.name == name)

    def parameter_vector(self) -> np.ndarray:
        return np.array([v for f in self.parameters for v in f.values])


def c_prefix(name: str) -> str:
    """A variant name as the prefix of C symbols (other characters become '_'; a leading digit gets
    ``v``)."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return ident if ident[:1].isalpha() else f"v{ident}"


def check_variant(study: Study, spec: ControllerSpec, source: str) -> None:
    """Raise :class:`StudyError` (naming the file, the field and the fix) when ``spec`` on the study's
    board cannot run on a board's raw readings."""
    board = study.implementation
    where = f"{source}: "
    if board is None:
        raise StudyError(
            f"{where}has no implementation: section. Fix: add one (docs/board.md): the firmware is the controller "
            "on that board"
        )
    if board.encoder.counts_per_rev is None:
        raise StudyError(
            f"{where}implementation.encoder.counts_per_rev is not given (an exact encoder). Fix: give the encoder's "
            "counts per motor revolution: the firmware reads encoder counts"
        )
    per_turn = board.encoder.counts_per_rev * study.plant.reduction_ratio
    if per_turn > INT32_MAX:
        raise StudyError(
            f"{where}implementation.encoder.counts_per_rev x plant.reduction_ratio = {per_turn:g} counts per joint "
            f"revolution exceed an int32_t count ({INT32_MAX}). Fix: at most "
            f"{INT32_MAX // study.plant.reduction_ratio:g} counts per motor revolution"
        )
    if board.gauges.adc_bits is None:
        raise StudyError(
            f"{where}implementation.gauges.adc_bits is not given (no ADC). Fix: give adc_bits and "
            "full_scale_per_m: the firmware reads ADC codes"
        )
    if board.velocity.estimate == "ideal":
        raise StudyError(
            f"{where}implementation.velocity.estimate is ideal (the plant's true rate). Fix: use difference or "
            "filtered: the firmware estimates the rate from the encoder"
        )
    structure = ControllerStructure.of(spec)
    if structure.parts.fast_control and not structure.observer:
        index = [c.name for c in study.controllers].index(spec.name)
        raise StudyError(
            f"{where}controllers[{index}] ({spec.name}) has observer: false: its law reads the true curvature rate, "
            "which a board does not measure. Fix: remove observer: false, or leave this variant out (--variant)"
        )


def _parameters_read(step: ca.Function, n_parameters: int) -> list[int]:
    """The positions in the board's parameter vector of the parameters ``step`` reads."""
    args = step.sx_in()
    reads = ca.which_depends(ca.vertcat(*step.call(args)), args[-1], 1, False)
    assert len(reads) == n_parameters
    return [k for k, read in enumerate(reads) if read]


def _fields(signals: list[Signal], values: list[float]) -> list[ParameterField]:
    """Parameters grouped into struct fields: ``name[1..n]`` become one array ``name``."""
    out: list[ParameterField] = []
    k = 0
    while k < len(signals):
        base = signals[k].name.split("[")[0]
        j = k + 1
        while signals[k].name.endswith("[1]") and j < len(signals) and signals[j].name.split("[")[0] == base:
            j += 1
        out.append(ParameterField(base, tuple(signals[k:j]), tuple(values[k:j]), k))
        k = j
    return out


def _memory_groups() -> list[MemoryGroup]:
    groups: list[MemoryGroup] = []
    for k, cell in enumerate(CONTROLLER_MEMORY):
        name = cell.name.removeprefix("held.")
        name = "z" if name.startswith("board_z_") else re.sub(r"(_x|_y|_phi|\[\d+\])$", "", name)
        if groups and groups[-1].name == name:
            last = groups[-1]
            groups[-1] = MemoryGroup(name, last.offset, (*last.units, cell.unit), last.description)
        else:
            description = cell.description or name
            if name == "z":
                description = "observer state z = X^ - D X_f1 (X^f1 of legs 1-3, then X^f2)"
            elif name == "eta":
                description = "rigid pose eta at the last instant (x, y, phi): the next Newton start"
            groups.append(MemoryGroup(name, k, (cell.unit,), re.sub(r" (of )?(leg|motor|drive) \d", "", description)))
    return groups


def firmware_definition(
    study: Study, spec: ControllerSpec, real: str = "double", source: str = ""
) -> FirmwareDefinition:
    """The firmware module of variant ``spec`` on the study's board in ``real`` precision."""
    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, not {real!r}")
    check_variant(study, spec, source or study.name)
    bound = board_system(study, spec)
    system = bound.system
    controller = controller_system(study, spec).system
    function, kept, ports = _firmware_function(system, controller, spec.kind, real)
    signals = [system.parameters[k] for k in kept]
    values = [float(bound.values[k]) for k in kept]
    board = study.implementation
    assert board is not None
    return FirmwareDefinition(
        variant=spec.name,
        prefix=c_prefix(spec.name),
        real=real,
        study=study.name,
        label=spec.label or spec.kind,
        kind=spec.kind,
        discretization=study.discretization(spec),
        function=function,
        parameters=_fields(signals, values),
        memory=_memory_groups(),
        outputs=ports,
        sample_period_s=board.sample_period_s,
    )


_FUNCTIONS: dict[tuple, tuple[ca.Function, list[int], tuple[Port, ...]]] = {}


def _firmware_function(system, controller, kind: str, real: str) -> tuple[ca.Function, list[int], tuple[Port, ...]]:
    """The module's SX function, the positions of its parameters in the board's vector and its
    output ports (once per process per structure and precision: the numbers are parameters)."""
    key = (system.name, system.digest(), kind, real)
    if key in _FUNCTIONS:
        return _FUNCTIONS[key]
    step = controller_step(controller, kind, single=real == "float")
    names = system.parameter_names
    kept = _parameters_read(step, system.n_parameters)
    k_index = ca.SX.sym("sample_index")
    counts, codes = ca.SX.sym("encoder_counts", 3), ca.SX.sym("adc_codes", 3)
    memory = ca.SX.sym("memory", len(CONTROLLER_MEMORY))
    p_fw = ca.SX.sym("p", len(kept))
    by_name = dict(zip([names[k] for k in kept], ca.vertsplit(p_fw)))
    p = ca.vertcat(*[by_name.get(n, ca.SX(0.0)) for n in names])
    cell = {c.name: memory[k] for k, c in enumerate(CONTROLLER_MEMORY)}
    t = k_index * by_name["board_sample_period_s"]
    last_eta = ca.vertcat(*[cell[f"held.eta_{a}"] for a in ("x", "y", "phi")])
    start_pose = ca.vertcat(*[by_name[f"trajectory_start[{i}]"] for i in (1, 2, 3)])
    newton_start = ca.if_else(cell["started"] > 0, last_eta, start_pose)
    true_curvature_rate = ca.SX.sym("m_dot", 3)
    result = step(t, counts, codes, ca.SX.zeros(3), true_curvature_rate, newton_start, memory, p)
    out = dict(zip(step.name_out(), result))
    out["motor_command"] = out["command"] / by_name["model_reduction_ratio"]
    if ca.depends_on(ca.vertcat(out["memory_next"], out["command"]), true_curvature_rate):
        raise StudyError(f"{system.name} reads the true curvature rate; a board cannot run it")
    # a part of the law that reads the true curvature rate (bs's X_f2, from it) is no reading of a board
    ports = tuple(port for port in OUTPUT_PORTS if not ca.depends_on(out[port.name], true_curvature_rate))
    y = ca.vertcat(*[out[port.name] for port in ports])
    function = ca.Function(
        f"{system.name}_law",
        [k_index, counts, codes, memory, p_fw],
        [out["memory_next"], y],
        ["sample_index", "encoder_counts", "adc_codes", "memory", "p"],
        ["memory_next", "y"],
        {"cse": True},
    )
    _FUNCTIONS[key] = (function, kept, ports)
    return _FUNCTIONS[key]
