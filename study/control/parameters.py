"""A controller's parameter vector: gains, the eps^2 scale, the trajectory and its model of the plant.

Every entry is a named signal with its unit, bounds and description, read off the study's typed
fields (:mod:`~pm3rrr.study.definitions.study`), so the loader, the JSON Schema, the systems and the FMUs
state each bound once.  The gains may change while a simulation runs (an FMU's tunable
parameters); the rest is fixed.  The trajectory lives in the controller.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pm3rrr.study.definitions.study import ControllerSpec, Gains, Poly9TrajectorySpec, Study
from pm3rrr.study.model.parameters import field_signals, plant_parameter_signals, vector_names
from pm3rrr.study.systems.signals import Signal

GAIN_NAMES = ("c1", "c2", "k_f", "h_p", "h_v", "eps1", "delta1", "delta2")
MODEL_PREFIX = "model_"


@lru_cache(maxsize=1)
def controller_parameters() -> tuple[Signal, ...]:
    """The controller's parameters, in the order of its parameter vector."""
    gains = [s for g in GAIN_NAMES for s in field_signals(Gains, g, f"gain_{g}", variability="tunable")]
    traj = (
        field_signals(Poly9TrajectorySpec, "start", "trajectory_start", "trajectory start (x m, y m, phi rad)")
        + field_signals(
            Poly9TrajectorySpec, "displacement", "trajectory_displacement", "trajectory displacement (m, m, rad)"
        )
        + field_signals(Poly9TrajectorySpec, "duration_s", "trajectory_duration_s", "trajectory move time t_d [s]")
    )
    return (
        *gains,
        *field_signals(ControllerSpec, "epsilon_sq_scale", description="eps^2 as a multiple of 1/k_s"),
        Signal(
            "stiffness_cancelling",
            "1",
            "1: tau_f keeps the (J22)0 k~ X^f1 term, 0: it is dropped (im_nc)",
            1.0,
            0.0,
            1.0,
        ),
        *traj,
        *plant_parameter_signals(MODEL_PREFIX, "controller-model plant parameter: {}"),
    )


def controller_parameter_names() -> list[str]:
    return [s.name for s in controller_parameters()]


def controller_parameter_values(study: Study, spec: ControllerSpec) -> np.ndarray:
    """The numbers of the controller's parameter vector (order :func:`controller_parameters`)."""
    g = spec.gains
    traj = study.trajectory
    start = traj.start if traj.kind == "poly9" else traj.pose
    disp = traj.displacement if traj.kind == "poly9" else (0.0, 0.0, 0.0)
    return np.concatenate(
        [
            [getattr(g, n) for n in GAIN_NAMES],
            [spec.epsilon_sq_scale],
            [float(spec.stiffness_cancelling)],
            start,
            disp,
            [traj.duration_s],
            spec.controller_plant(study.plant).to_vector(),
        ]
    )


def named(p) -> dict[str, object]:
    """The entries of a controller parameter vector ``p`` (numbers or CasADi) by name."""
    return {name: p[k] for k, name in enumerate(controller_parameter_names())}


def model_vector(entries: dict[str, object]) -> list:
    """The controller-model plant parameters from :func:`named` entries, in the plant vector's order."""
    return [entries[MODEL_PREFIX + n] for n in vector_names()]


def trajectory_of(entries: dict[str, object], vector) -> tuple:
    """(start, displacement, duration) of the trajectory from :func:`named` entries (``vector`` makes
    a 3-vector: ``ca.vertcat`` or ``np.array``)."""
    start = vector(*[entries[f"trajectory_start[{k}]"] for k in (1, 2, 3)])
    disp = vector(*[entries[f"trajectory_displacement[{k}]"] for k in (1, 2, 3)])
    return start, disp, entries["trajectory_duration_s"]
