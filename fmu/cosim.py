"""Drive the FMUs through fmpy: open-loop plant runs and plant + controller co-simulation.

The co-simulation is the importer's view of the closed loop: at each communication point the
plant's sensor outputs go to the controller, the controller's torque goes to the plant, then both
take one ``doStep`` with their inputs held (zero-order hold, ``canInterpolateInputs=false``).
The result is a time-series table with the columns of ``study/columns.py``, like the engine's.

A controller on a board (a study with ``implementation:``) is coupled as the sampled-data loop
wires it (:data:`~pm3rrr.study.control.closedloop.BOARD_WIRES`: its true-signal inputs and the Newton
start too, its drives' ``torque`` to the plant's torque); at a communication step of the sample
period the master's order -- sensors in, torque out, both step -- is the engine's: the board
samples at t_k, and its torque acts on the plant over [t_k, t_k+1].
"""

from __future__ import annotations

import time
from ctypes import POINTER, c_double
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (
    FMU2Model,
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Integer,
    fmi2Real,
    fmi2ValueReference,
)

from pm3rrr.study.control.board import BOARD_INPUTS, BOARD_OUTPUTS
from pm3rrr.study.control.closedloop import BOARD_WIRES, LOOP_WIRES, loop_output_ports
from pm3rrr.study.control.controller import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from pm3rrr.study.model.plant import PLANT_INPUTS, PLANT_OUTPUTS
from pm3rrr.study.run import columns as C

from .study_fmus import SAMPLE_PERIOD


def _signals(ports, name: str) -> list[str]:
    return next(p.signal_names for p in ports if p.name == name)


@dataclass(frozen=True)
class Wiring:
    """How a master couples the plant FMU and a controller FMU, read off the loop's wires:
    (plant output, controller input) sensor pairs, (controller output, plant input) torque pairs
    (a co-simulation of the pair has no disturbance: the actuator's command is the plant's torque)
    and the controller outputs a run records."""

    sensor_pairs: list[tuple[str, str]]
    torque_pairs: list[tuple[str, str]]
    controller_record: list[str] = field(default_factory=list)


def wiring(wires: dict[str, str], controller_inputs, controller_outputs, skip: tuple[str, ...] = ()) -> Wiring:
    """The :class:`Wiring` of the loop ``wires`` (``skip``: controller inputs without FMU variables)."""
    sensors = [
        (out, inp)
        for dst, src in wires.items()
        if dst.startswith("controller.") and src.startswith("plant.") and dst not in skip
        for out, inp in zip(
            _signals(PLANT_OUTPUTS, src.split(".", 1)[1]), _signals(controller_inputs, dst.split(".", 1)[1])
        )
    ]
    command = wires["actuator.command"].split(".", 1)[1]
    torques = list(zip(_signals(controller_outputs, command), _signals(PLANT_INPUTS, "tau")))
    return Wiring(sensors, torques, [s for port in controller_outputs for s in port.signal_names])


#: a continuous controller FMU (it keeps its Newton start in memory: the pose -> eta_guess wire has
#: no variables there)
CONTINUOUS = wiring(LOOP_WIRES, CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, skip=("controller.eta_guess",))
#: a controller on a board: every board input from the plant, its drives' torque to the plant's torque
BOARD = wiring(BOARD_WIRES, BOARD_INPUTS, BOARD_OUTPUTS)
#: the sensors as the loop wires them: (plant FMU output, controller FMU input) variable pairs
SENSOR_PAIRS = CONTINUOUS.sensor_pairs
SENSORS = [out for out, _ in SENSOR_PAIRS]
#: the torque: the controller's command to the plant's input
TORQUE_PAIRS = CONTINUOUS.torque_pairs
TORQUES = [inp for _, inp in TORQUE_PAIRS]
PLANT_RECORD = [s for port in PLANT_OUTPUTS for s in port.signal_names]
CONTROLLER_RECORD = CONTINUOUS.controller_record


@dataclass
class Fmu:
    """An extracted FMU and its variables by name."""

    path: Path
    unzipdir: str
    description: Any  # fmpy's ModelDescription
    refs: dict[str, int]

    @classmethod
    def open(cls, path: Path | str) -> Fmu:
        path = Path(path)
        md = read_model_description(str(path))
        return cls(path, extract(str(path)), md, {v.name: v.valueReference for v in md.modelVariables})

    def vrs(self, names: list[str]) -> list[int]:
        return [self.refs[n] for n in names]

    @property
    def inputs(self) -> set[str]:
        return {v.name for v in self.description.modelVariables if v.causality == "input"}

    @property
    def sample_period_s(self) -> float | None:
        """The sample period T [s] of a sampled FMU (a board, or a loop with one: the start value of its
        parameter ``board_sample_period_s``, or ``controller.board_sample_period_s``); None otherwise."""
        for v in self.description.modelVariables:
            if v.causality == "parameter" and v.name.split(".")[-1] == SAMPLE_PERIOD:
                return float(v.start)
        return None

    @property
    def on_board(self) -> bool:
        """A controller on a board (a sampled FMU with the board's inputs and outputs)."""
        return SAMPLE_PERIOD in self.refs

    def wiring(self) -> Wiring:
        """How this controller FMU couples to the plant FMU."""
        return BOARD if self.on_board else CONTINUOUS

    def instantiate(self, name: str, kind: str = "CoSimulation", logger=None):
        """A fresh instance (FMU2Slave or FMU2Model), instantiated; free it with ``freeInstance``."""
        cls = FMU2Slave if kind == "CoSimulation" else FMU2Model
        ident = self.description.coSimulation if kind == "CoSimulation" else self.description.modelExchange
        inst = cls(
            guid=self.description.guid,
            unzipDirectory=self.unzipdir,
            modelIdentifier=ident.modelIdentifier,
            instanceName=name,
        )
        inst.instantiate(loggingOn=False, callbacks=_callbacks(logger) if logger else None)
        return inst


_KEEP_ALIVE: list = []  # ctypes callbacks must outlive every instance that might call them


def _callbacks(logger) -> fmi2CallbackFunctions:
    """fmi2 callbacks with a Python ``logger(env, instance, status, category, message)``.

    No varargs proxy (fmpy's is one global slot): our FMUs pass complete messages without format
    arguments, so the Python callback can be called directly."""
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    _KEEP_ALIVE.append(callbacks)
    return callbacks


def start(inst, t_stop: float, inputs: dict[str, float] | None = None, fmu: Fmu | None = None) -> None:
    """setupExperiment, initialization mode (setting ``inputs``, variables of ``fmu``), exit initialization."""
    inst.setupExperiment(startTime=0.0, stopTime=t_stop)
    inst.enterInitializationMode()
    if inputs:
        if fmu is None:
            raise ValueError("start: setting inputs needs the FMU whose variables they are")
        inst.setReal(fmu.vrs(list(inputs)), list(inputs.values()))
    inst.exitInitializationMode()


def open_loop_cs(plant: Fmu, torque_zoh, t_stop: float, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Co-simulate the plant FMU alone under ``torque_zoh(t)`` [N m] held over each step.

    Returns times (n,) and platform poses (n, 3)."""
    inst = plant.instantiate("plant_open_loop")
    n = int(round(t_stop / step_s))
    try:
        start(inst, t_stop)
        pose_vr, tau_vr = plant.vrs(["pose_x", "pose_y", "pose_phi"]), plant.vrs(TORQUES)
        times, poses = [0.0], [inst.getReal(pose_vr)]
        for k in range(n):
            t = k * step_s
            inst.setReal(tau_vr, list(torque_zoh(t)))
            inst.doStep(currentCommunicationPoint=t, communicationStepSize=step_s)
            times.append((k + 1) * step_s)
            poses.append(inst.getReal(pose_vr))
        inst.terminate()
    finally:
        inst.freeInstance()
    return np.array(times), np.array(poses)


def open_loop_me(plant: Fmu, torque_zoh, t_stop: float, hold_s: float, sample_s: float) -> tuple:
    """Integrate the plant FMU in Model Exchange with scipy's Radau (rtol 1e-11) under a torque held
    on a grid of ``hold_s``; each hold boundary is an event where the input changes.

    Returns times (n,) and platform poses (n, 3) on a grid of ``sample_s``."""
    from scipy.integrate import solve_ivp

    inst = plant.instantiate("plant_model_exchange", kind="ModelExchange")
    n_x = len(plant.description.derivatives)
    pose_vr, tau_vr = plant.vrs(["pose_x", "pose_y", "pose_phi"]), plant.vrs(TORQUES)
    buffer = np.zeros(n_x)
    pointer = buffer.ctypes.data_as(POINTER(c_double))

    def set_states(t, y):
        inst.setTime(t)
        buffer[:] = y
        inst.setContinuousStates(pointer, n_x)

    def rhs(t, y):
        set_states(t, y)
        inst.getDerivatives(pointer, n_x)
        return buffer.copy()

    try:
        start(inst, t_stop)
        inst.newDiscreteStates()
        inst.enterContinuousTimeMode()
        inst.getNominalsOfContinuousStates(pointer, n_x)
        nominal = buffer.copy()
        inst.getContinuousStates(pointer, n_x)
        x = buffer.copy()
        times, poses = [0.0], [inst.getReal(pose_vr)]
        edges = np.arange(0.0, t_stop + 0.5 * hold_s, hold_s)
        per = int(round(hold_s / sample_s))
        for t0, t1 in zip(edges[:-1], edges[1:]):
            inst.enterEventMode()
            inst.setReal(tau_vr, list(torque_zoh(t0)))
            inst.newDiscreteStates()
            inst.enterContinuousTimeMode()
            grid = np.linspace(t0, t1, per + 1)
            sol = solve_ivp(rhs, (t0, t1), x, method="Radau", t_eval=grid, rtol=1e-11, atol=1e-13 * nominal)
            for t, y in zip(sol.t[1:], sol.y[:, 1:].T):
                set_states(t, y)
                times.append(t)
                poses.append(inst.getReal(pose_vr))
            x = sol.y[:, -1]
            set_states(t1, x)
            inst.completedIntegratorStep()
        inst.terminate()
    finally:
        inst.freeInstance()
    return np.array(times), np.array(poses)


class Exchange:
    """Outputs of one instance to inputs of another through arrays allocated once (fmpy's
    ``getReal``/``setReal`` build new ctypes arrays at every call: most of the master's cost at
    10,000 steps)."""

    def __init__(self, source_vrs: list[int], target_vrs: list[int]):
        n = len(source_vrs)
        self.n, self.source, self.target = n, source_vrs, target_vrs
        self._source = (fmi2ValueReference * n)(*source_vrs)
        self._target = (fmi2ValueReference * n)(*target_vrs)
        self._orders = (fmi2Integer * n)(*([1] * n))
        self._value, self._rate, self._previous = (fmi2Real * n)(), (fmi2Real * n)(), None

    def values(self, source, target) -> None:
        """Copy the values across."""
        source.fmi2GetReal(source.component, self._source, self.n, self._value)
        target.fmi2SetReal(target.component, self._target, self.n, self._value)

    def rates_since_last(self, target, step_s: float) -> None:
        """Hand the target the rates (values copied now - values copied a step before) / step_s
        (fmi2SetRealInputDerivatives): the linear extrapolation of a held input."""
        now = self._value[:]
        if self._previous is not None:
            for i in range(self.n):
                self._rate[i] = (now[i] - self._previous[i]) / step_s
            target.fmi2SetRealInputDerivatives(target.component, self._target, self.n, self._orders, self._rate)
        self._previous = now

    def derivatives(self, source, target) -> None:
        """Copy the first time derivatives across (fmi2GetRealOutputDerivatives -> fmi2SetRealInputDerivatives)."""
        source.fmi2GetRealOutputDerivatives(source.component, self._source, self.n, self._orders, self._value)
        target.fmi2SetRealInputDerivatives(target.component, self._target, self.n, self._orders, self._value)


@dataclass
class CosimRun:
    timeseries: pd.DataFrame
    step_s: float
    wall_time_s: float


def cosimulate(
    plant: Fmu,
    controller: Fmu,
    variant: str,
    t_stop: float,
    step_s: float,
    output_times: np.ndarray,
    input_derivatives: bool = True,
    torque_extrapolation: bool = False,
) -> CosimRun:
    """Plant and controller FMUs coupled at communication step ``step_s`` [s] on [0, t_stop].

    With ``input_derivatives`` the plant's sensor output derivatives (fmi2GetRealOutputDerivatives)
    are handed to the controller (fmi2SetRealInputDerivatives), which then extrapolates its inputs
    linearly over the step instead of holding them; the torque is held unless ``torque_extrapolation``
    (never for a controller on a board: its torque is held, as a board holds it).  Samples are taken
    at the communication points nearest to ``output_times`` (which should be multiples of the step).
    """
    wall = time.perf_counter()
    link = controller.wiring()
    if torque_extrapolation and controller.on_board:
        raise ValueError(
            f"{controller.path.name} is a controller on a board: its torque is held between instants; "
            "couple it with a held torque (coupling hold or sensor_derivatives)"
        )
    n = int(round(t_stop / step_s))
    wanted = {int(round(t / step_s)): float(t) for t in output_times}  # step index -> output time
    pairs = [(out, inp) for out, inp in link.sensor_pairs if inp in controller.inputs]
    p_inst, c_inst = plant.instantiate(f"plant_{variant}"), controller.instantiate(variant)
    rows, times = [], []
    try:
        start(p_inst, t_stop)
        py = p_inst.getReal(plant.vrs([out for out, _ in pairs]))
        start(c_inst, t_stop, dict(zip([inp for _, inp in pairs], py)), controller)
        sensors = Exchange(plant.vrs([out for out, _ in pairs]), controller.vrs([inp for _, inp in pairs]))
        torques = Exchange(
            controller.vrs([out for out, _ in link.torque_pairs]), plant.vrs([inp for _, inp in link.torque_pairs])
        )
        p_out_vr, c_out_vr = plant.vrs(PLANT_RECORD), controller.vrs(link.controller_record)
        for k in range(n + 1):
            if k > 0:  # every step exchanges only what couples; the rest is read at output times
                sensors.values(p_inst, c_inst)
            if input_derivatives:
                sensors.derivatives(p_inst, c_inst)
            if k in wanted:
                times.append(wanted[k])
                rows.append(p_inst.getReal(p_out_vr) + c_inst.getReal(c_out_vr))
            torques.values(c_inst, p_inst)
            if torque_extrapolation:
                torques.rates_since_last(p_inst, step_s)
            if k < n:
                t = k * step_s
                p_inst.doStep(currentCommunicationPoint=t, communicationStepSize=step_s)
                c_inst.doStep(currentCommunicationPoint=t, communicationStepSize=step_s)
        p_inst.terminate()
        c_inst.terminate()
    finally:
        p_inst.freeInstance()
        c_inst.freeInstance()
    raw = pd.DataFrame(rows, columns=pair_columns(link))
    frame = to_timeseries(raw, np.array(times), variant)
    return CosimRun(frame, step_s, time.perf_counter() - wall)


def pair_columns(link: Wiring = CONTINUOUS) -> list[str]:
    """The plant FMU's and the controller FMU's recorded outputs, named as a closed-loop FMU names
    them (``plant.<signal>``, ``controller.<signal>``)."""
    return [f"plant.{v}" for v in PLANT_RECORD] + [f"controller.{v}" for v in link.controller_record]


def to_timeseries(raw: pd.DataFrame, times: np.ndarray, variant: str) -> pd.DataFrame:
    """FMU outputs named as a closed-loop FMU names them -> the study's time-series table, by the one
    map of :func:`~pm3rrr.study.run.columns.timeseries_frame`.  A co-simulation of plant and
    controller FMUs has no actuator and no tracking part: the applied torque is the command (a
    board's drive torque, else the law's ``tau``) and the error p - X_d is formed here, as those
    parts form them."""
    ports = loop_output_ports()
    values = {
        key: raw[port.signal_names].to_numpy()
        for key, port in ports.items()
        if all(name in raw for name in port.signal_names)
    }
    applied = BOARD_WIRES["actuator.command"].split(".", 1)[1]  # the drives' torque
    board_command = [f"controller.{s}" for s in _signals(BOARD_OUTPUTS, applied)]
    command = raw[board_command].to_numpy() if all(c in raw for c in board_command) else values["controller.tau"]
    values.setdefault("actuator.tau", command)
    values.setdefault("tracking.error", values["plant.pose"] - values["controller.reference"])
    return C.timeseries_frame(variant, np.asarray(times, float), values)
