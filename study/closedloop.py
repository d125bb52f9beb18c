"""The closed loop: plant, sensors and controller as one state derivative (SPEC 2.5, 4, 8).

State y = (x, xhat): the plant's 12 states and the observer's 6.  The controller
sees only theta, theta_dot and m (and, in the "observer off" ablation, the true
mdot).  Its rigid forward kinematics starts Newton from the plant pose p: that is
only a start value within a few mm of the answer, the converged eta depends on
theta alone.

The derivative and its exact Jacobian are CasADi functions, so the stiff solver
gets d ydot / d y without finite differences.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .controller import N_OBSERVER, OUTPUT_NAMES, ControllerFunctions
from .plant import STATE_NAMES, PlantModel

OBSERVER_NAMES = tuple(f"xf1_hat{i}" for i in (1, 2, 3)) + tuple(f"xf2_hat{i}" for i in (1, 2, 3))
#: typical magnitude of each closed-loop state; atol_i = atol_scale * typical_i (SPEC 8)
TYPICAL_SIZE = np.array([1e-3] * 3 + [0.1] * 3 + [1.0] * 3 + [10.0] * 3 + [1.0] * 3 + [10.0] * 3)


@dataclass
class ClosedLoop:
    plant: PlantModel
    controller: ControllerFunctions

    def __post_init__(self) -> None:
        n_x = 12
        y = ca.SX.sym("y", n_x + N_OBSERVER)
        t = ca.SX.sym("t")
        x, xhat = y[0:n_x], y[n_x:]
        theta, theta_dot = self.plant._motor(x, *self.plant._extra_values)
        ctrl_args = [t, theta, theta_dot, x[3:6], xhat, x[0:3], x[9:12]]
        if self.controller.tunable:
            ctrl_args.append(self.controller.param_values)
        outs = dict(zip(OUTPUT_NAMES, self.controller.function(*ctrl_args)))
        xdot = self.plant.rhs(x, outs["tau"], *self.plant._extra_values)
        ydot = ca.vertcat(xdot, outs["xhat_dot"])
        self.rhs = ca.Function("closed_loop", [t, y], [ydot])
        self.rhs_jacobian = ca.Function("closed_loop_jac", [t, y], [ca.jacobian(ydot, y)])
        self.outputs = ca.Function("closed_loop_outputs", [t, y], [outs[n] for n in OUTPUT_NAMES],
                                   ["t", "y"], list(OUTPUT_NAMES))

    @property
    def state_names(self) -> tuple[str, ...]:
        return STATE_NAMES + OBSERVER_NAMES

    def initial_state(self, pose) -> np.ndarray:
        """Plant at rest at ``pose`` with straight links; observer per SPEC 4."""
        x0 = self.plant.rest_state(pose)
        theta, theta_dot = self.plant.motor(x0)
        return np.concatenate([x0, self.controller.initial_observer(theta, theta_dot, x0[3:6], x0[0:3])])

    def derivative(self, t: float, y: np.ndarray) -> np.ndarray:
        return np.array(self.rhs(t, y)).ravel()

    def jacobian(self, t: float, y: np.ndarray) -> np.ndarray:
        return np.array(self.rhs_jacobian(t, y))

    def controller_outputs(self, times: np.ndarray, states: np.ndarray) -> dict[str, np.ndarray]:
        """Controller outputs along a trajectory: name -> (n, k) array."""
        mapped = self.outputs.map(len(times))
        outs = mapped(np.asarray(times).reshape(1, -1), np.asarray(states).T)
        return {n: np.array(o).T for n, o in zip(OUTPUT_NAMES, outs)}
