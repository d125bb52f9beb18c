"""The controller variants bs, sp, im as one CasADi function and one system each (SPEC 4).

Inputs (the sensors of SPEC 2.5 plus the controller's own state):
  t [s], theta [rad], theta_dot [rad/s], m [1/m], xhat = (X^f1, X^f2) observer state,
  eta_guess [m, m, rad] (Newton start of the rigid FK; the last eta), mdot_true [1/(m s)]
  (read only by the "observer off" ablation), and, when tunable, the parameter vector.
Outputs: tau, tau0, tau2 (the eps^2 tau2 applied), tauf [N m], xhat_dot, eta,
  manifold_curvature [1/m], xf1, xf2 (the fast variables the controller uses),
  xf1_measured (X_f1 from the gauges) and xf2_true (z2 - eps h10' from mdot_true;
  ground truth for the observer plots, not used by the control law unless the
  observer is off).

One function per *structure* (kind, observer, switching, stiffness-cancelling term): gains,
epsilon^2 scale, trajectory and the controller-model plant parameters are always inputs, so a
structure is built once and serves every run that differs only in numbers (the engine, sweeps and
FMUs alike).  The function is an MX graph over a few CSE-reduced SX functions (rigid FK, the slow
part with h10, h10', h10'' along the flow, the epsilon^2 coefficients, the correction); each is
small enough to compile at -O2.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from pm3rrr.study.systems.cache import cached_parts, has_cached_parts
from .backstepping import backstepping_torque, designed_acceleration
from pm3rrr.study.model.ctrlmodel import ControllerModel
from pm3rrr.study.model.kinematics import forward_rigid_expression
from .manifold import along_flow, corrective_torque, h10_reduced, h12
from .observer import observer_derivative
from pm3rrr.study.model.parameters import N_PARAMETERS, DerivedPlant, PlantParameters, vector_names
from .sliding import sliding_torque
from pm3rrr.study.systems.symbolic import solve
from pm3rrr.study.spec.study import ControllerSpec, Gains, Study
from pm3rrr.study.systems.system import Signal, System, make_system_functions, pose_port, vector_port
from pm3rrr.study.model.trajectory import reference_expressions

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
    """The numbers of the controller's parameter vector (order :func:`controller_parameter_names`)."""
    g = spec.gains
    traj = study.trajectory
    start = traj.start if traj.kind == "poly9" else traj.pose
    disp = traj.displacement if traj.kind == "poly9" else (0.0, 0.0, 0.0)
    return np.concatenate([[getattr(g, n) for n in GAIN_NAMES], [spec.epsilon_sq_scale], start, disp,
                           [traj.duration_s], spec.controller_plant(study.plant).to_vector()])


N_CONTROLLER_PARAMETERS = len(GAIN_NAMES) + 1 + 7 + N_PARAMETERS


@dataclass(frozen=True)
class ControllerStructure:
    """What changes the controller's function (everything else is a parameter)."""

    kind: str
    observer: bool = True
    switching: str = "sat"
    stiffness_cancelling: bool = True

    @classmethod
    def of(cls, spec: ControllerSpec) -> "ControllerStructure":
        return cls(spec.kind, spec.observer, spec.switching, spec.stiffness_cancelling)


def _unpack(p):
    """Named pieces of the controller parameter vector (numbers or CasADi)."""
    k = len(GAIN_NAMES)
    gains = {name: p[i] for i, name in enumerate(GAIN_NAMES)}
    return gains, p[k], p[k + 1:k + 4], p[k + 4:k + 7], p[k + 7], p[k + 8:k + 8 + N_PARAMETERS]


_CSE = {"cse": True}


@lru_cache(maxsize=None)
def _slow_functions(with_correction: bool) -> dict[str, ca.Function]:
    """The controllers' SX parts (:func:`_build_slow_functions`), from the disk cache when there."""
    return cached_parts("controller_parts", _parts_key(with_correction), lambda: _build_slow_functions(with_correction))


def _parts_key(with_correction: bool) -> dict:
    return {"with_correction": with_correction}


def part_set(structure: ControllerStructure) -> bool:
    """Which set of SX parts a structure is made of (im and im_nc share theirs): with the correction."""
    return structure.kind == "im"


def missing_parts(structures) -> list[ControllerStructure]:
    """One of ``structures`` per set of SX parts not in the disk cache yet: what
    :func:`build_parts` should build, e.g. side by side."""
    groups = {}
    for structure in structures:
        groups.setdefault(part_set(structure), structure)
    return [s for with_correction, s in groups.items()
            if not has_cached_parts("controller_parts", _parts_key(with_correction))]


def build_parts(structure: ControllerStructure) -> None:
    """Build (or load) the SX parts of ``structure`` into the disk cache."""
    _slow_functions(part_set(structure))


def _build_slow_functions(with_correction: bool) -> dict[str, ca.Function]:
    """The slow part as CSE-reduced SX functions of (eta, eta_dot, t, params) (SPEC 4).

    ``slow``: tau0, h10, h10', h10'' (exact derivatives along the slow closed loop, by AD) and the
    order-0 blocks the rest needs; ``correction`` (im only): eps^2-free tau2 and h12 from them.
    """
    model = ControllerModel(PlantParameters(), tunable=True)
    psym = ca.SX.sym("params", N_CONTROLLER_PARAMETERS)
    gains, eps_sq_scale, start, disp, duration, plant_vec = _unpack(psym)
    derived = DerivedPlant.from_vector([plant_vec[k] for k in range(N_PARAMETERS)])
    k_s = derived.link_stiffness_nm3
    k_tilde = k_s * (eps_sq_scale / k_s)
    c1, c2 = gains["c1"], gains["c2"]

    eta, eta_dot, t = ca.SX.sym("eta", 3), ca.SX.sym("eta_dot", 3), ca.SX.sym("t")
    terms = model.order0(eta, eta_dot, plant_vec)
    ref = reference_expressions(t, start, disp, duration)
    accel = designed_acceleration(eta, eta_dot, ref, c1, c2)
    tau0 = backstepping_torque(terms, accel)
    slow_state, flow = ca.vertcat(eta, eta_dot, t), ca.vertcat(eta_dot, accel, 1.0)
    # differentiate the CSE-reduced h10 (not the raw graph) so h10' and h10'' stay small
    h_fn = ca.Function("h10", [eta, eta_dot, t, psym], [h10_reduced(terms, accel, k_tilde)], {"cse": True})
    h = h_fn(eta, eta_dot, t, psym)
    h_dot = along_flow(h, slow_state, flow)
    hd_fn = ca.Function("h10_dot", [eta, eta_dot, t, psym], [h, h_dot], {"cse": True})
    h, h_dot = hd_fn(eta, eta_dot, t, psym)
    h_ddot = along_flow(h_dot, slow_state, flow)
    jinv_dot = ca.reshape(ca.jtimes(ca.vec(terms.jac_eta_theta), eta, eta_dot), 3, 3)
    args, names = [eta, eta_dot, t, psym], ["eta", "eta_dot", "t", "params"]
    blocks = [terms.j12, terms.j22, terms.jac_theta_eta]
    block_names = ["j12", "j22", "jac"]
    if with_correction:  # h10'' and d/dt J^-1 only where tau2 and h12 need them
        blocks, block_names = [h_ddot, jinv_dot, *blocks], ["h10_ddot", "jinv_dot", *block_names]
    out = {"slow": (ca.Function("ctrl_slow" + ("_im" if with_correction else ""), args,
                                     [tau0, h, h_dot, *blocks], names, ["tau0", "h10", "h10_dot", *block_names], _CSE))}
    if with_correction:
        hs, hds, hdds = ca.SX.sym("h", 3), ca.SX.sym("h_dot", 3), ca.SX.sym("h_ddot", 3)
        jd = ca.SX.sym("jinv_dot", 3, 3)
        first = model.first_order(eta, eta_dot, hs, hds, plant_vec)
        tau2 = corrective_torque(terms, first, hs, hds, hdds, jd, k_tilde, c1, c2, derived.tip_shape_m2,
                                 derived.l1_m)
        h2 = h12(terms, first, tau2, hs, hdds, k_tilde)
        out["correction"] = (ca.Function("ctrl_correction", [eta, eta_dot, hs, hds, hdds, jd, psym], [tau2, h2],
                                              ["eta", "eta_dot", "h10", "h10_dot", "h10_ddot", "jinv_dot", "params"],
                                              ["tau2", "h12"], _CSE))
    th, guess = ca.SX.sym("theta", 3), ca.SX.sym("eta_guess", 3)
    plant_sym = ca.SX.sym("plant_params", N_PARAMETERS)
    d_sym = DerivedPlant.from_vector([plant_sym[k] for k in range(N_PARAMETERS)])
    eta_fk = forward_rigid_expression(d_sym, th, guess)
    jac_fk = ca.substitute(model.order0(eta, ca.DM.zeros(3), plant_sym).jac_theta_eta, eta, eta_fk)
    out["fk"] = ca.Function("ctrl_fk", [th, guess, plant_sym], [eta_fk, jac_fk], ["theta", "eta_guess", "params"],
                            ["eta", "jac"], _CSE)
    return out


@lru_cache(maxsize=None)
def controller_function(structure: ControllerStructure, sym=ca.MX) -> ca.Function:
    """The sensors -> torque map of one structure (inputs :data:`INPUT_NAMES` + params, outputs
    :data:`OUTPUT_NAMES`): with ``sym=ca.MX`` a graph calling the SX parts of
    :func:`_slow_functions` (small C functions for the FMUs), with ``ca.SX`` those parts inlined
    (one SX function, whose Jacobian AD reduces best)."""
    kind = structure.kind
    parts = _slow_functions(kind == "im")
    t = sym.sym("t")
    theta, theta_dot, m = sym.sym("theta", 3), sym.sym("theta_dot", 3), sym.sym("m", 3)
    xhat, guess, mdot_true = sym.sym("xhat", N_OBSERVER), sym.sym("eta_guess", 3), sym.sym("mdot_true", 3)
    p = sym.sym("params", N_CONTROLLER_PARAMETERS)
    gains, eps_sq_scale, _, _, _, plant_vec = _unpack(p)
    k_s = DerivedPlant.from_vector([plant_vec[k] for k in range(N_PARAMETERS)]).link_stiffness_nm3
    eps_sq = eps_sq_scale / k_s
    eps = eps_sq**0.5
    k_tilde = k_s * eps_sq

    # the converged Newton FK depends on theta alone (SPEC 2.5, implicit function theorem): its
    # start value carries no derivative, so the Jacobian needs no sweep through the guess
    eta, jac = parts["fk"](theta, ca.stop_diff(guess, 1) if sym is ca.MX else guess, plant_vec)
    eta_dot = solve(jac, theta_dot)
    slow = parts["slow"](eta=eta, eta_dot=eta_dot, t=t, params=p)
    h_v, h_dot_v = slow["h10"], slow["h10_dot"]
    if kind == "im":
        corr = parts["correction"](eta=eta, eta_dot=eta_dot, h10=h_v, h10_dot=h_dot_v, h10_ddot=slow["h10_ddot"],
                                   jinv_dot=slow["jinv_dot"], params=p)
        tau2_applied, manifold_z = eps_sq * corr["tau2"], h_v + eps_sq * corr["h12"]
    else:
        tau2_applied, manifold_z = sym.zeros(3), h_v

    z1, z2 = m / eps_sq, mdot_true / eps
    xf1 = z1 - manifold_z
    xf2_model = z2 - eps * h_dot_v  # SPEC 4: the fast velocity to the order kept
    if kind == "bs":
        xhat_dot, tau_f = sym.zeros(N_OBSERVER), sym.zeros(3)
        xf1_used, xf2_used = xf1, xf2_model
    else:
        if structure.observer:
            d1, d2 = observer_derivative(xf1, xhat[0:3], xhat[3:6], eps, gains["eps1"], gains["h_p"], gains["h_v"])
            xhat_dot = ca.vertcat(d1, d2)
            xf1_used, xf2_used = xhat[0:3], xhat[3:6]
        else:
            xhat_dot = sym.zeros(N_OBSERVER)
            xf1_used, xf2_used = xf1, xf2_model
        fast_terms = _FastTerms(j12=slow["j12"], j22=slow["j22"], jac_theta_eta=slow["jac"])
        tau_f = sliding_torque(fast_terms, xf1_used, xf2_used, k_tilde, gains["k_f"], gains["delta1"],
                               gains["delta2"], structure.switching, structure.stiffness_cancelling)
    tau = slow["tau0"] + tau2_applied + tau_f
    inputs = [t, theta, theta_dot, m, xhat, guess, mdot_true, p]
    outputs = [tau, slow["tau0"], tau2_applied, tau_f, xhat_dot, eta, eps_sq * manifold_z, xf1_used, xf2_used,
               xf1, xf2_model]
    name = f"controller_{kind}" + ("" if structure.observer else "_noobs") + \
        ("" if structure.switching == "sat" else "_sign") + ("" if structure.stiffness_cancelling else "_nc")
    opts = {"cse": True} if sym is ca.SX else {}
    return ca.Function(name, inputs, outputs, list(INPUT_NAMES) + ["params"], list(OUTPUT_NAMES), opts)


@dataclass
class ControllerFunctions:
    """One built controller variant: its function and the study's parameter values."""

    spec: ControllerSpec
    function: ca.Function
    jacobian: ca.Function  # d xhat_dot / d xhat (6x6), same inputs
    param_values: np.ndarray
    tunable: bool = True  # the function always takes the parameter vector as its last input
    param_names: list[str] = field(default_factory=controller_parameter_names)
    param_descriptions: list[str] = field(default_factory=_descriptions)

    @property
    def trajectory_start(self) -> np.ndarray:
        return np.asarray(self.param_values[9:12])

    def evaluate(self, t, theta, theta_dot, m, xhat, eta_guess, mdot_true=np.zeros(3)) -> dict[str, np.ndarray]:
        """Numeric outputs by name."""
        outs = self.function(t, theta, theta_dot, m, xhat, eta_guess, mdot_true, self.param_values)
        return {n: np.array(o).ravel() for n, o in zip(OUTPUT_NAMES, outs)}

    def initial_observer(self, theta, theta_dot, m, eta_guess=None, t0: float = 0.0) -> np.ndarray:
        """The initial observer state (:func:`initial_observer_state`)."""
        guess = self.trajectory_start if eta_guess is None else eta_guess
        out = self.evaluate(t0, theta, theta_dot, m, np.zeros(N_OBSERVER), guess)
        return initial_observer_state(self.spec.kind, out["xf1_measured"])


def initial_observer_state(kind: str, xf1_measured):
    """X^f1(t0) = X_f1(t0) from the measured curvature, X^f2(t0) = 0 (SPEC 4); zeros for bs.

    Works on numbers and CasADi expressions (the FMUs evaluate it in C)."""
    if kind == "bs":
        return np.zeros(N_OBSERVER) if isinstance(xf1_measured, np.ndarray) else type(xf1_measured).zeros(N_OBSERVER)
    if isinstance(xf1_measured, np.ndarray):
        return np.concatenate([xf1_measured, np.zeros(3)])
    return ca.vertcat(xf1_measured, type(xf1_measured).zeros(3))


def build_controller(study: Study, spec: ControllerSpec, tunable: bool = True, sym=ca.SX) -> ControllerFunctions:
    """The function of controller variant ``spec`` of ``study`` (built once per structure).

    ``tunable`` is accepted for compatibility: the function always takes the parameters.  The
    default SX form inlines into SX expressions (the FMU generator's); ``sym=ca.MX`` gives the
    graph of SX parts the engine's systems use."""
    fn = controller_function(ControllerStructure.of(spec), sym)
    return ControllerFunctions(spec=spec, function=fn, jacobian=_observer_jacobian(fn),
                               param_values=controller_parameter_values(study, spec))


@lru_cache(maxsize=None)
def _observer_jacobian(fn: ca.Function) -> ca.Function:
    sym = fn.sx_in() if fn.is_a("SXFunction") else fn.mx_in()
    xhat_dot = fn.call(sym)[OUTPUT_NAMES.index("xhat_dot")]
    return ca.Function(f"{fn.name()}_jac", sym, [ca.jacobian(xhat_dot, sym[4])], fn.name_in(), ["dxhat_dot_dxhat"])


# --- the controller as a system ---------------------------------------------------------------------
#: the observer states with their units and typical sizes (atol scale, FMU nominal): X_f1 = m/eps^2 - ...
#: is in N m^2 (m [1/m] times k_s [N m^3]); X_f2 = eps dX_f1/dt in N^(1/2) m^(1/2) / s
OBSERVER_STATES = tuple(Signal(f"observer_xf{k}[{i}]", unit, f"observer state X^f{k} of leg {i}", typical)
                        for k, unit, typical in ((1, "N.m2", 1.0), (2, "N^(1/2).m^(1/2)/s", 10.0)) for i in (1, 2, 3))
CONTROLLER_INPUTS = (
    vector_port("theta", "rad", "motor angle of leg {i} (encoder)"),
    vector_port("theta_dot", "rad/s", "motor rate of leg {i} (encoder)"),
    vector_port("m", "1/m", "root curvature of active link {i} (strain gauge)"),
    vector_port("m_dot", "1/(m.s)", "true curvature rate of link {i} (read only when the observer is off)"),
    pose_port("eta_guess", "Newton start of the rigid forward kinematics"),
)
CONTROLLER_OUTPUTS = (
    vector_port("tau", "N.m", "joint torque command of leg {i}"),
    vector_port("tau0", "N.m", "backstepping (slow) torque of leg {i}"),
    vector_port("tau2", "N.m", "applied eps^2 tau2 corrective torque of leg {i}"),
    vector_port("tauf", "N.m", "sliding-mode fast torque of leg {i}"),
    pose_port("eta", "rigid pose FK_rigid(theta) seen by the controller"),
    vector_port("manifold_curvature", "1/m", "curvature on the manifold, leg {i}"),
    vector_port("xf1", "N.m2", "fast variable X_f1 used by the control law, leg {i}"),
    vector_port("xf2", "N^(1/2).m^(1/2)/s", "fast velocity X_f2 used by the control law, leg {i}"),
    vector_port("xf1_measured", "N.m2", "X_f1 from the strain gauges, leg {i}"),
    vector_port("xf2_true", "N^(1/2).m^(1/2)/s", "z2 - eps h10' from the true curvature rate, leg {i}"),
)


def controller_system(study: Study, spec: ControllerSpec) -> tuple[System, np.ndarray]:
    """Controller variant ``spec`` as a system (states X^f1, X^f2) and its parameter values."""
    structure = ControllerStructure.of(spec)
    names, descriptions = controller_parameter_names(), _descriptions()
    params = tuple(Signal(n, "", d) for n, d in zip(names, descriptions))

    def build():
        fn = controller_function(structure, ca.MX)
        t, x, u, p = ca.MX.sym("t"), ca.MX.sym("x", N_OBSERVER), ca.MX.sym("u", 15), ca.MX.sym("p", len(params))
        # inlined (no call of an MX function): AD then sees which parts a seed reaches
        outs = dict(zip(OUTPUT_NAMES, fn.call([t, u[0:3], u[3:6], u[6:9], x, u[12:15], u[9:12], p], True, False)))
        y = ca.vertcat(*[outs[port.name] for port in CONTROLLER_OUTPUTS])
        return make_system_functions(fn.name(), (t, x, u, p), outs["xhat_dot"], y)

    key = {"structure": structure.__dict__}
    system = System(f"controller_{spec.name}", OBSERVER_STATES, CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, params,
                    key, build)
    return system, controller_parameter_values(study, spec)


@dataclass
class _FastTerms:
    """The order-0 blocks the sliding torque needs, evaluated at the measured eta."""

    j12: object
    j22: object
    jac_theta_eta: object
