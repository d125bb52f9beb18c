"""Signals and ports: the names, units, sizes and bounds a system declares (no CasADi here, so the
study loader, the JSON Schema and the command line read them without loading a model)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal


@dataclass(frozen=True)
class Signal:
    """One scalar: a state, an entry of a port, a memory cell or a parameter.

    ``unit`` is an SI unit as :mod:`.units` spells it ('1' = dimensionless); ``typical`` its
    typical magnitude (the atol scale of a state, an FMU nominal); ``minimum``/``maximum`` the
    values it may take (a parameter's bounds, checked by the study loader and the FMUs alike);
    ``variability`` says whether a parameter may change while a simulation runs ("tunable", an
    FMU's tunable parameter) or only before it starts ("fixed").
    """

    name: str
    unit: str = "1"
    description: str = ""
    typical: float = 1.0
    minimum: float = -math.inf
    maximum: float = math.inf
    variability: Literal["fixed", "tunable"] = "fixed"

    def renamed(self, name: str) -> Signal:
        return replace(self, name=name)


@dataclass(frozen=True)
class Port:
    """A named vector of signals (an input or an output of a system)."""

    name: str
    signals: tuple[Signal, ...]

    @property
    def size(self) -> int:
        return len(self.signals)

    @property
    def signal_names(self) -> list[str]:
        return [s.name for s in self.signals]

    def prefixed(self, part: str) -> Port:
        """The port as a composite names it: ``part.name``, its signals ``part.<signal>``."""
        return Port(f"{part}.{self.name}", tuple(s.renamed(f"{part}.{s.name}") for s in self.signals))


def vector_port(name: str, unit: str, description: str, count: int = 3, **kwargs) -> Port:
    """A port ``name`` with entries ``name[1..count]``; ``{i}`` in the description is the index."""
    return Port(
        name, tuple(Signal(f"{name}[{i}]", unit, description.format(i=i), **kwargs) for i in range(1, count + 1))
    )


def pose_port(name: str, description: str) -> Port:
    """A planar pose port: ``name_x`` [m], ``name_y`` [m], ``name_phi`` [rad]."""
    return Port(
        name,
        tuple(
            Signal(f"{name}_{axis}", unit, f"{description}, {axis}")
            for axis, unit in (("x", "m"), ("y", "m"), ("phi", "rad"))
        ),
    )
