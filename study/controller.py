"""The controller variants bs, sp, im as one CasADi function each (SPEC 4).

Inputs (the sensors of SPEC 2.5 plus the controller's own state):
  t [s], theta [rad], theta_dot [rad/s], m [1/m], xhat = (X^f1, X^f2) observer state,
  eta_guess [m, m, rad] (Newton start of the rigid FK; the last eta), mdot_true [1/(m s)]
  (read only by the "observer off" ablation), and, when tunable, the parameter vector.
Outputs: tau, tau0, tau2 (the eps^2 tau2 applied), tauf [N m], xhat_dot, eta,
  manifold_curvature [1/m], xf1, xf2 (the fast variables the controller uses),
  xf1_measured (X_f1 from the gauges) and xf2_true (z2 - eps h10' from mdot_true;
  ground truth for the observer plots, not used by the control law unless the
  observer is off).

The same builder gives the constant-folded function the Python engine integrates
and the tunable function the controller FMUs are generated from.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .backstepping import backstepping_torque, designed_acceleration
from .ctrlmodel import ControllerModel
from .kinematics import forward_rigid_expression
from .manifold import along_flow, corrective_torque, h10, h12
from .observer import observer_derivative
from .parameters import N_PARAMETERS, DerivedPlant, vector_names
from .sliding import sliding_torque
from .spec import ControllerSpec, Gains, Study
from .trajectory import reference_expressions

GAIN_NAMES = ("c1", "c2", "k_f", "h_p", "h_v", "eps1", "delta1", "delta2")
INPUT_NAMES = ("t", "theta", "theta_dot", "m", "xhat", "eta_guess", "mdot_true")
OUTPUT_NAMES = ("tau", "tau0", "tau2", "tauf", "xhat_dot", "eta", "manifold_curvature", "xf1", "xf2",
                "xf1_measured", "xf2_true")
N_OBSERVER = 6


def controller_parameter_names() -> list[str]:
    """Entries of the tunable controller parameter vector, in order."""
    traj = [f"trajectory_start[{k}]" for k in (1, 2, 3)] + [f"trajectory_displacement[{k}]" for k in (1, 2, 3)]
    return ([f"gain_{g}" for g in GAIN_NAMES] + ["epsilon_sq_scale"] + traj + ["trajectory_duration_s"]
            + [f"model_{n}" for n in vector_names()])


def _descriptions() -> list[str]:
    return ([Gains.model_fields[g].description for g in GAIN_NAMES] + ["eps^2 as a multiple of 1/k_s"]
            + ["trajectory start (x m, y m, phi rad)"] * 3 + ["trajectory displacement (m, m, rad)"] * 3
            + ["trajectory move time t_d [s]"] + [f"controller-model plant parameter {n}" for n in vector_names()])


def controller_parameter_values(study: Study, spec: ControllerSpec) -> np.ndarray:
    g = spec.gains
    traj = study.trajectory
    start = traj.start if traj.kind == "poly9" else traj.pose
    disp = traj.displacement if traj.kind == "poly9" else (0.0, 0.0, 0.0)
    return np.concatenate([[getattr(g, n) for n in GAIN_NAMES], [spec.epsilon_sq_scale], start, disp,
                           [traj.duration_s], spec.controller_plant(study.plant).to_vector()])


@dataclass
class ControllerFunctions:
    """One built controller variant."""

    spec: ControllerSpec
    function: ca.Function
    jacobian: ca.Function  # d xhat_dot / d xhat (6x6), same inputs
    tunable: bool
    param_values: np.ndarray
    param_names: list[str] = field(default_factory=controller_parameter_names)
    param_descriptions: list[str] = field(default_factory=_descriptions)
    trajectory_start: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def _args(self, t, theta, theta_dot, m, xhat, eta_guess, mdot_true):
        args = [t, theta, theta_dot, m, xhat, eta_guess, mdot_true]
        return args + ([self.param_values] if self.tunable else [])

    def evaluate(self, t, theta, theta_dot, m, xhat, eta_guess, mdot_true=np.zeros(3)) -> dict[str, np.ndarray]:
        """Numeric outputs by name."""
        outs = self.function(*self._args(t, theta, theta_dot, m, xhat, eta_guess, mdot_true))
        return {n: np.array(o).ravel() for n, o in zip(OUTPUT_NAMES, outs)}

    def initial_observer(self, theta, theta_dot, m, eta_guess=None, t0: float = 0.0) -> np.ndarray:
        """X^f1(t0) = X_f1(t0) from the measured curvature, X^f2(t0) = 0 (SPEC 4)."""
        guess = self.trajectory_start if eta_guess is None else eta_guess
        out = self.evaluate(t0, theta, theta_dot, m, np.zeros(N_OBSERVER), guess)
        return np.concatenate([out["xf1_measured"], np.zeros(3)]) if self.spec.kind != "bs" else np.zeros(N_OBSERVER)


def build_controller(study: Study, spec: ControllerSpec, tunable: bool = False) -> ControllerFunctions:
    """Build the CasADi function of one controller variant of ``study``."""
    values = controller_parameter_values(study, spec)
    if tunable:
        psym = ca.SX.sym("params", len(values))
        p = [psym[k] for k in range(len(values))]
    else:
        psym, p = None, [float(v) for v in values]
    gains = dict(zip(GAIN_NAMES, p[0:8]))
    eps_sq_scale = p[8]
    start, disp, duration = ca.vertcat(*p[9:12]), ca.vertcat(*p[12:15]), p[15]
    plant_vec = p[16:16 + N_PARAMETERS]
    plant_params = spec.controller_plant(study.plant)
    model = ControllerModel(plant_params, tunable=tunable)
    model_params = ca.vertcat(*plant_vec) if tunable else None
    derived = DerivedPlant.from_vector(plant_vec) if tunable else plant_params.derived()

    k_s = derived.link_stiffness_nm3
    eps_sq = eps_sq_scale / k_s
    eps = eps_sq**0.5
    k_tilde = k_s * eps_sq
    phi_l, l1 = derived.tip_shape_m2, derived.l1_m
    c1, c2 = gains["c1"], gains["c2"]

    # --- slow part, as a function of (eta, eta_dot, t) so it can be differentiated along the flow
    eta_s, eta_dot_s, t_s = ca.SX.sym("eta", 3), ca.SX.sym("eta_dot", 3), ca.SX.sym("t")
    terms = model.order0(eta_s, eta_dot_s, model_params)
    ref = reference_expressions(t_s, start, disp, duration)
    accel = designed_acceleration(eta_s, eta_dot_s, ref, c1, c2)
    tau0 = backstepping_torque(terms, accel)
    h = h10(terms, tau0, k_tilde)
    slow_state = ca.vertcat(eta_s, eta_dot_s, t_s)
    flow = ca.vertcat(eta_dot_s, accel, 1.0)
    h_dot = along_flow(h, slow_state, flow)
    h_ddot = along_flow(h_dot, slow_state, flow)
    jinv_dot = ca.reshape(ca.jtimes(ca.vec(terms.jac_eta_theta), eta_s, eta_dot_s), 3, 3)
    dj22_h = model.dj22_dm_along(eta_s, h, model_params)
    tau2 = corrective_torque(terms, dj22_h, h, h_dot, h_ddot, jinv_dot, k_tilde, c1, c2, phi_l, l1)
    h2 = h12(terms, dj22_h, tau2, h, h_dot, h_ddot, k_tilde)
    slow_inputs = [eta_s, eta_dot_s, t_s] + ([psym] if tunable else [])
    slow = ca.Function("slow", slow_inputs, [tau0, h, h_dot, tau2, h2, terms.j12, terms.j22, terms.jac_theta_eta])

    # --- the sensors -> torque map
    t = ca.SX.sym("t")
    theta, theta_dot, m = ca.SX.sym("theta", 3), ca.SX.sym("theta_dot", 3), ca.SX.sym("m", 3)
    xhat, guess, mdot_true = ca.SX.sym("xhat", N_OBSERVER), ca.SX.sym("eta_guess", 3), ca.SX.sym("mdot_true", 3)
    eta = forward_rigid_expression(derived, theta, guess)
    jac = model.order0(eta, ca.DM.zeros(3), model_params).jac_theta_eta
    eta_dot = ca.solve(jac, theta_dot)
    tau0_v, h_v, h_dot_v, tau2_v, h12_v, j12, j22, jac_v = slow(eta, eta_dot, t, *([psym] if tunable else []))

    kind = spec.kind
    z1 = m / eps_sq
    z2 = mdot_true / eps
    manifold_z = h_v + eps_sq * h12_v if kind == "im" else h_v
    xf1 = z1 - manifold_z
    xf2_model = z2 - eps * h_dot_v  # SPEC 4: the fast velocity to the order kept
    if kind == "bs":
        xhat_dot = ca.SX.zeros(N_OBSERVER)
        tau_f = ca.SX.zeros(3)
        xf1_used, xf2_used = xf1, xf2_model
    else:
        if spec.observer:
            d1, d2 = observer_derivative(xf1, xhat[0:3], xhat[3:6], eps, gains["eps1"], gains["h_p"], gains["h_v"])
            xhat_dot = ca.vertcat(d1, d2)
            xf1_used, xf2_used = xhat[0:3], xhat[3:6]
        else:
            xhat_dot = ca.SX.zeros(N_OBSERVER)
            xf1_used, xf2_used = xf1, xf2_model
        fast_terms = _FastTerms(j12=j12, j22=j22, jac_theta_eta=jac_v)
        tau_f = sliding_torque(fast_terms, xf1_used, xf2_used, k_tilde, gains["k_f"], gains["delta1"],
                               gains["delta2"], spec.switching, spec.stiffness_cancelling)
    tau2_applied = eps_sq * tau2_v if kind == "im" else ca.SX.zeros(3)
    tau = tau0_v + tau2_applied + tau_f

    inputs = [t, theta, theta_dot, m, xhat, guess, mdot_true] + ([psym] if tunable else [])
    in_names = list(INPUT_NAMES) + (["params"] if tunable else [])
    outputs = [tau, tau0_v, tau2_applied, tau_f, xhat_dot, eta, eps_sq * manifold_z, xf1_used, xf2_used,
               xf1, xf2_model]
    function = ca.Function(f"controller_{spec.name}", inputs, outputs, in_names, list(OUTPUT_NAMES))
    jacobian = ca.Function(f"controller_{spec.name}_jac", inputs, [ca.jacobian(xhat_dot, xhat)], in_names,
                           ["dxhat_dot_dxhat"])
    return ControllerFunctions(spec=spec, function=function, jacobian=jacobian, tunable=tunable,
                               param_values=values, trajectory_start=np.asarray(values[9:12]))


@dataclass
class _FastTerms:
    """The order-0 blocks the sliding torque needs, evaluated at the measured eta."""

    j12: ca.SX
    j22: ca.SX
    jac_theta_eta: ca.SX
