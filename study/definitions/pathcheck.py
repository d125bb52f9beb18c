"""Checks of a desired trajectory before solving: reachable, and away from singularities.

:func:`check_trajectory_reachable` raises :class:`PathError` naming the time, the
pose and the reason; the study loader adds the file and the field.
"""

from __future__ import annotations

import numpy as np

from pm3rrr.study.model.kinematics import Kinematics, KinematicsError
from pm3rrr.study.model.trajectory import Trajectory


class PathError(ValueError):
    """The desired path leaves the workspace or meets a singularity."""


TRAJECTORY_SAMPLES = 241  # poses checked along [0, t_d] before refining between them
PEAKS_REFINED = 3  # largest sampled condition numbers searched around for a peak between samples
_TRAJECTORY_FIX = (
    "Fix: move the trajectory (start, displacement) inside the workspace and away from "
    "singularities, or change the plant geometry."
)


def _determinant(kin: Kinematics, pose: np.ndarray) -> float:
    return float(np.linalg.det(kin.jacobian_theta_eta(pose)))


def _singular_crossing(kin: Kinematics, traj: Trajectory, t_a: float, t_b: float) -> float:
    """Bisect [t_a, t_b], where det(dtheta/deta) changes sign, down to the singular time [s]."""
    sign_a = np.sign(_determinant(kin, traj.evaluate([t_a])[0, 0]))
    for _ in range(40):
        t_m = 0.5 * (t_a + t_b)
        if np.sign(_determinant(kin, traj.evaluate([t_m])[0, 0])) == sign_a:
            t_a = t_m
        else:
            t_b = t_m
    return 0.5 * (t_a + t_b)


#: the golden ratio's conjugate, (sqrt 5 - 1) / 2: the bracket's shrink per step of the peak search
_GOLDEN = 0.5 * (5.0**0.5 - 1.0)


def _condition_peak(kin: Kinematics, traj: Trajectory, t_a: float, t_b: float) -> tuple[float, float]:
    """The largest condition number on [t_a, t_b] [s] and its time: a golden-section search to 1e-6 of
    the bracket (about 30 evaluations; a few microseconds each, where importing an optimizer costs a
    third of a second at every study load)."""

    def cond(t: float) -> float:
        return kin.condition_number(traj.evaluate([t])[0, 0])

    tol = 1e-6 * (t_b - t_a)
    c, d = t_b - _GOLDEN * (t_b - t_a), t_a + _GOLDEN * (t_b - t_a)
    fc, fd = cond(c), cond(d)
    while t_b - t_a > tol:
        if fc >= fd:  # the peak lies in [t_a, d]
            t_b, d, fd = d, c, fc
            c = t_b - _GOLDEN * (t_b - t_a)
            fc = cond(c)
        else:  # in [c, t_b]
            t_a, c, fc = c, d, fd
            d = t_a + _GOLDEN * (t_b - t_a)
            fd = cond(d)
    best = max((fc, c), (fd, d), (cond(t_a), t_a), (cond(t_b), t_b))
    return float(best[0]), float(best[1])


def check_trajectory_reachable(study) -> None:
    """Every pose of ``study``'s desired trajectory must be reachable and away from singularities.

    The poses are checked at :data:`TRAJECTORY_SAMPLES` times; where det(dtheta/deta)
    changes sign between two of them the path crosses a singularity, which bisection
    locates however narrow the spike of the condition number is, and around the
    largest sampled condition numbers a golden-section search finds peaks between samples.
    """
    kin = Kinematics(study.plant.derived(), condition_limit=study.condition_limit)
    traj = study.trajectory.build()
    times = np.linspace(0.0, study.trajectory.duration_s, TRAJECTORY_SAMPLES)
    poses = traj.evaluate(times)[:, 0, :]
    signs, conds = [], []
    for t, pose in zip(times, poses):
        try:
            kin.check_pose(pose)
        except KinematicsError as exc:
            raise PathError(f"at t = {t:.4g} s the desired {exc}. {_TRAJECTORY_FIX}") from None
        signs.append(np.sign(_determinant(kin, pose)))
        conds.append(kin.condition_number(pose))
    for k in np.flatnonzero(np.diff(signs)):
        t_s = _singular_crossing(kin, traj, times[k], times[k + 1])
        pose = traj.evaluate([t_s])[0, 0]
        raise PathError(
            f"the desired path crosses a singularity near t = {t_s:.4g} s "
            f"(pose x={pose[0]:.6g} m, y={pose[1]:.6g} m, phi={pose[2]:.6g} rad: det(dtheta/deta) "
            f"changes sign, the condition number exceeds any limit). {_TRAJECTORY_FIX}"
        )
    for k in np.argsort(conds)[::-1][:PEAKS_REFINED]:
        peak, t_p = _condition_peak(kin, traj, times[max(k - 1, 0)], times[min(k + 1, len(times) - 1)])
        if peak > study.condition_limit:
            raise PathError(
                f"near t = {t_p:.4g} s the desired pose is near a singularity: "
                f"condition number {peak:.3g} exceeds condition_limit = {study.condition_limit:.3g} "
                f"between the sampled poses. {_TRAJECTORY_FIX}"
            )
