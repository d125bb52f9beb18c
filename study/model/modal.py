"""Natural frequencies of the flexible modes, linearised at rest (for `pm3rrr model info`).

At rest (qdot = 0, tau = 0) the linearised plant is M(q0) dq'' + K dq = 0 with
K = d^2U/dq^2 = diag(0, 0, 0, k_s, ..., k_s) (3 n elastic coordinates for n modes per link;
foreshortening is of second order and does not change them at rest).  Two boundary conditions:

- motors locked: theta fixed, so dq lies in the null space N of dtheta/dq and
  the modes solve (N' K N) v = w^2 (N' M N) v (3 n elastic modes);
- motors free: the full problem; three rigid-body modes at 0 Hz and 3 n
  elastic modes.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from .plant import PlantModel


def natural_frequencies_hz(plant: PlantModel, pose, motors: str = "locked") -> np.ndarray:
    """Frequencies [Hz] of the elastic modes at ``pose`` with straight links, ascending.

    ``motors`` is ``"locked"`` or ``"free"``; for free motors the three rigid-body
    (zero-frequency) modes are dropped.
    """
    n = plant.n_elastic
    q0 = np.concatenate([np.asarray(pose, float), np.zeros(n)])
    mass = plant.mass_matrix(q0)
    stiffness = np.diag([0.0, 0.0, 0.0] + [plant.derived.link_stiffness_nm3] * n)
    if motors == "locked":
        basis = sla.null_space(plant.input_matrix(q0).T)
        mass, stiffness = basis.T @ mass @ basis, basis.T @ stiffness @ basis
    elif motors != "free":
        raise ValueError(f"motors must be 'locked' or 'free', not {motors!r}")
    omega_sq = sla.eigh(stiffness, mass, eigvals_only=True)
    omega_sq = np.sort(omega_sq)[-n:]  # the elastic modes; free motors add three zeros below
    return np.sqrt(np.clip(omega_sq, 0.0, None)) / (2 * np.pi)
