"""Open-loop simulation of a mechanical model under a prescribed torque tau(t) [N m].

The model runs as a system (:meth:`~pm3rrr.study.model.plant.MechanicalModel.work_system`) whose
state carries the work W = int tau . theta_dot dt [J], so the energy balance
E(t) - E(0) = W(t) can be checked to solver precision.  Its Jacobian is the system's
(A, and B for nothing: the torque is a known function of time).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pm3rrr.study.model.plant import MechanicalModel
from pm3rrr.study.systems.derived import jacobian_function
from pm3rrr.study.systems.solver import Solution, integrate

TorqueFn = Callable[[float], np.ndarray]


def simulate_open_loop(
    model: MechanicalModel,
    torque: TorqueFn,
    x0: np.ndarray,
    t_stop: float,
    *,
    t_eval: np.ndarray | None = None,
    track_work: bool = False,
    method: str = "Radau",
    rtol: float = 1e-9,
    atol: float | np.ndarray = 1e-12,
) -> Solution:
    """Integrate the model from ``x0`` [SI] under ``torque(t)`` on [0, t_stop] [s].

    With ``track_work`` the returned states carry one more column: the work done
    by the motors [J].
    """
    system = model.work_system()
    dynamics, jac = system.functions["dynamics"], jacobian_function(system, ())
    params = np.concatenate(model.parameter_values) if model.parameter_values else np.zeros(0)

    def fun(t, y):
        return np.asarray(dynamics(t, y, torque(t), params, [])[0]).ravel()

    def jacobian(t, y):
        return np.asarray(jac(t, y, torque(t), params, [])[0])

    atol_w = atol if np.isscalar(atol) else np.append(atol, np.min(atol))
    traj = integrate(fun, jacobian, np.append(x0, 0.0), t_stop, t_eval=t_eval, method=method, rtol=rtol, atol=atol_w)
    if not track_work:
        traj.x = traj.x[:, :-1]
    return traj
