"""The controllers' SX building blocks, built once per set and kept in the function cache (SPEC 4).

Each controller's law is an MX graph over a few CSE-reduced SX functions: the rigid FK, the slow
part with h10, h10', h10'' along the slow closed loop, and (with the manifold correction) the
eps^2 coefficients and the correction.  Each is small enough to compile at -O2; im and im_nc
share their set, so do bs and sp.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from pm3rrr.study.model.ctrlmodel import ControllerModel
from pm3rrr.study.model.kinematics import forward_rigid_expression
from pm3rrr.study.model.parameters import N_PARAMETERS, DerivedPlant, PlantParameters
from pm3rrr.study.model.trajectory import reference_expressions
from pm3rrr.study.systems.cache import cached_parts, has_cached_parts

from .backstepping import backstepping_torque, designed_acceleration
from .manifold import along_flow, corrective_torque, h10_reduced, h12
from .parameters import GAIN_NAMES, controller_parameters, model_vector, named, trajectory_of
from .variants import ControllerStructure

_CSE = {"cse": True}


def with_correction(structure: ControllerStructure) -> bool:
    """Which set of SX parts a structure is made of: with the manifold correction or without."""
    return structure.parts.manifold_correction


@cache
def part_functions(correction: bool) -> dict[str, ca.Function]:
    """The SX parts (:func:`_build`), from the disk cache when there."""
    return cached_parts("controller_parts", _key(correction), lambda: _build(correction))


def _key(correction: bool) -> dict:
    return {"with_correction": correction}


def missing_parts(structures) -> list[ControllerStructure]:
    """One of ``structures`` per set of SX parts not in the disk cache yet: what
    :func:`build_parts` should build, e.g. side by side."""
    groups: dict[bool, ControllerStructure] = {}
    for structure in structures:
        groups.setdefault(with_correction(structure), structure)
    return [s for correction, s in groups.items() if not has_cached_parts("controller_parts", _key(correction))]


def build_parts(structure: ControllerStructure) -> None:
    """Build (or load) the SX parts of ``structure`` into the disk cache."""
    part_functions(with_correction(structure))


def _build(correction: bool) -> dict[str, ca.Function]:
    """The slow part as CSE-reduced SX functions of (eta, eta_dot, t, params) (SPEC 4).

    ``slow``: tau0, h10, h10', h10'' (exact derivatives along the slow closed loop, by AD) and the
    order-0 blocks the rest needs; ``correction``: eps^2-free tau2 and h12 from them; ``fk``: the
    rigid forward kinematics and its Jacobian.
    """
    model = ControllerModel(PlantParameters(), parameter_input=True)
    psym = ca.SX.sym("params", len(controller_parameters()))
    p = named(psym)
    gains = {g: p[f"gain_{g}"] for g in GAIN_NAMES}
    start, disp, duration = trajectory_of(p, ca.vertcat)
    plant_vec = ca.vertcat(*model_vector(p))
    derived = DerivedPlant.from_vector(model_vector(p))
    k_s = derived.link_stiffness_nm3
    k_tilde = k_s * (p["epsilon_sq_scale"] / k_s)
    c1, c2 = gains["c1"], gains["c2"]

    eta, eta_dot, t = ca.SX.sym("eta", 3), ca.SX.sym("eta_dot", 3), ca.SX.sym("t")
    terms = model.order0(eta, eta_dot, plant_vec)
    ref = reference_expressions(t, start, disp, duration)
    accel = designed_acceleration(eta, eta_dot, ref, c1, c2)
    tau0 = backstepping_torque(terms, accel)
    slow_state, flow = ca.vertcat(eta, eta_dot, t), ca.vertcat(eta_dot, accel, 1.0)
    # differentiate the CSE-reduced h10 (not the raw graph) so h10' and h10'' stay small
    h_fn = ca.Function("h10", [eta, eta_dot, t, psym], [h10_reduced(terms, accel, k_tilde)], _CSE)
    h = h_fn(eta, eta_dot, t, psym)
    h_dot = along_flow(h, slow_state, flow)
    hd_fn = ca.Function("h10_dot", [eta, eta_dot, t, psym], [h, h_dot], _CSE)
    h, h_dot = hd_fn(eta, eta_dot, t, psym)
    h_ddot = along_flow(h_dot, slow_state, flow)
    jinv_dot = ca.reshape(ca.jtimes(ca.vec(terms.jac_eta_theta), eta, eta_dot), 3, 3)
    args, names = [eta, eta_dot, t, psym], ["eta", "eta_dot", "t", "params"]
    blocks = [terms.j12, terms.j22, terms.jac_theta_eta, ref[0]]
    block_names = ["j12", "j22", "jac", "reference"]
    if correction:  # h10'' and d/dt J^-1 only where tau2 and h12 need them
        blocks, block_names = [h_ddot, jinv_dot, *blocks], ["h10_ddot", "jinv_dot", *block_names]
    out = {
        "slow": ca.Function(
            "ctrl_slow" + ("_im" if correction else ""),
            args,
            [tau0, h, h_dot, *blocks],
            names,
            ["tau0", "h10", "h10_dot", *block_names],
            _CSE,
        )
    }
    if correction:
        hs, hds, hdds = ca.SX.sym("h", 3), ca.SX.sym("h_dot", 3), ca.SX.sym("h_ddot", 3)
        jd = ca.SX.sym("jinv_dot", 3, 3)
        first = model.first_order(eta, eta_dot, hs, hds, plant_vec)
        tau2 = corrective_torque(terms, first, hs, hds, hdds, jd, k_tilde, c1, c2, derived.tip_shape_m2, derived.l1_m)
        h2 = h12(terms, first, tau2, hs, hdds, k_tilde)
        out["correction"] = ca.Function(
            "ctrl_correction",
            [eta, eta_dot, hs, hds, hdds, jd, psym],
            [tau2, h2],
            ["eta", "eta_dot", "h10", "h10_dot", "h10_ddot", "jinv_dot", "params"],
            ["tau2", "h12"],
            _CSE,
        )
    th, guess = ca.SX.sym("theta", 3), ca.SX.sym("eta_guess", 3)
    plant_sym = ca.SX.sym("plant_params", N_PARAMETERS)
    d_sym = DerivedPlant.from_vector([plant_sym[k] for k in range(N_PARAMETERS)])
    eta_fk = forward_rigid_expression(d_sym, th, guess)
    jac_fk = ca.substitute(model.order0(eta, ca.DM.zeros(3), plant_sym).jac_theta_eta, eta, eta_fk)
    out["fk"] = ca.Function(
        "ctrl_fk", [th, guess, plant_sym], [eta_fk, jac_fk], ["theta", "eta_guess", "params"], ["eta", "jac"], _CSE
    )
    return out
