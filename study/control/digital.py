"""The sampled-data loop: the plant in continuous time, the controller on a board (docs/board.md).

The parts, wired by port name like the continuous loop (:mod:`.closedloop`):

* ``plant``: the flexible plant;
* ``gauge_filter`` (when ``implementation.gauges.anti_alias_hz`` is given): a first-order analog
  low-pass on each gauge signal before the ADC;
* ``controller``: the board (:mod:`.board`), memory updated at the instants k T; its ``torque`` is
  the command through the drives' current loop, a first-order lag solved exactly;
* ``actuator`` and ``tracking`` as in the continuous loop.

Between instants only the plant (and the filters) are integrated, with the board's outputs held;
the compiled integrator ends a step at every instant and runs the update there, so the plant is
never integrated across a torque step.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from pm3rrr.study.definitions.study import ControllerSpec, Study
from pm3rrr.study.systems.connect import connect_bound
from pm3rrr.study.systems.signals import Signal, vector_port
from pm3rrr.study.systems.system import BoundSystem, System, make_system_functions

from .board import board_system

LEGS = 3


def first_order_lag(name: str, signal: str, unit: str, description: str, bandwidth: str, typical: float) -> System:
    """Three first-order lags y' = 2 pi f (u - y), f the parameter ``bandwidth`` [Hz]; input port
    ``input``, output port ``signal``; starting at zero (the loop starts at rest with straight links)."""
    states = tuple(Signal(f"{signal}[{i}]", unit, f"{description} {i}", typical) for i in (1, 2, 3))
    port = vector_port(signal, unit, f"{description} {{i}}")
    given = vector_port("input", unit, f"input of the {name}, leg {{i}}")

    def build():
        t, x, u = ca.SX.sym("t"), ca.SX.sym("x", LEGS), ca.SX.sym("u", LEGS)
        p, d = ca.SX.sym("p", 1), ca.SX.sym("d", 0)
        return make_system_functions(name, (t, x, u, p, d), 2 * math.pi * p[0] * (u - x), x, feedthrough=False)

    parameter = Signal(bandwidth, "Hz", f"bandwidth of the {name}", minimum=0.0)
    return System(
        name, states, (given,), (port,), (parameter,), {"lag": [name, signal, unit]}, build, feedthrough=False
    )


def digital_loop_system(
    study: Study, spec: ControllerSpec, parts: dict[str, BoundSystem], wires: dict[str, str]
) -> BoundSystem:
    """The sampled-data loop of ``spec`` on the study's board; ``parts`` holds the continuous loop's
    plant, actuator and tracking parts, ``wires`` the board's wires
    (:data:`~.closedloop.BOARD_WIRES`; an anti-alias filter is wired in here)."""
    board = study.implementation
    assert board is not None, "a digital loop needs the study's implementation: section"
    wires = dict(wires)
    loop: dict[str, BoundSystem] = {"plant": parts["plant"]}
    if board.gauges.anti_alias_hz is not None:
        lag = first_order_lag(
            "gauge_filter", "m", "1/m", "anti-alias filtered gauge signal of link", "anti_alias_hz", 1.0
        )
        loop["gauge_filter"] = BoundSystem(lag, np.array([board.gauges.anti_alias_hz]))
        wires["gauge_filter.input"] = "plant.m"
        wires["controller.m"] = "gauge_filter.m"
    loop["controller"] = board_system(study, spec)
    loop["actuator"], loop["tracking"] = parts["actuator"], parts["tracking"]
    structure = loop["controller"].system.name.removeprefix("board_")
    return connect_bound(f"loop_{structure}_board", loop, wires)
