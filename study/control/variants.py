"""The controller variants: a table of kinds and what each is made of (SPEC 4).

A *kind* (bs, sp, im) says which parts of the composite control law a controller has; a
*structure* is a kind with its ablations (observer, switching, stiffness-cancelling term), i.e.
everything that changes the controller's function (the numbers are parameters).  To add a kind,
add a row to :data:`KINDS` and, if it needs one, a part to :mod:`.parts` and a branch of the law
in :mod:`.controller` keyed on the row's flags, never on its name.
"""

from __future__ import annotations

from dataclasses import dataclass

from pm3rrr.study.definitions.study import ControllerSpec


@dataclass(frozen=True)
class Kind:
    """What a kind of controller is made of."""

    name: str
    description: str
    fast_control: bool  # the sliding-mode torque tau_f on the fast subsystem, with the observer (eqs. 39, 49)
    manifold_correction: bool  # the corrective torque eps^2 tau2 and the manifold's h12 (eqs. 9, 29)
    cost: int  # relative cost of one run: the expensive variants are handed out first


KINDS: dict[str, Kind] = {
    "bs": Kind(
        "bs", "backstepping on the rigid model (tau0 only)", fast_control=False, manifold_correction=False, cost=1
    ),
    "sp": Kind(
        "sp", "singular perturbation: tau0 + tau_f (p = 0)", fast_control=True, manifold_correction=False, cost=2
    ),
    "im": Kind(
        "im",
        "integral manifold: tau0 + eps^2 tau2 + tau_f (p = 2)",
        fast_control=True,
        manifold_correction=True,
        cost=3,
    ),
}


@dataclass(frozen=True)
class ControllerStructure:
    """What changes the controller's function (everything else is a parameter: the stiffness-cancelling
    term too, a 0/1 factor, so im and im_nc share one compiled loop)."""

    kind: str
    observer: bool = True
    switching: str = "sat"

    @classmethod
    def of(cls, spec: ControllerSpec) -> ControllerStructure:
        return cls(spec.kind, spec.observer, spec.switching)

    @property
    def parts(self) -> Kind:
        return KINDS[self.kind]

    @property
    def name(self) -> str:
        """e.g. ``im``, ``sp_noobs``, ``im_sign``: names the functions and cache entries."""
        return self.kind + ("" if self.observer else "_noobs") + ("" if self.switching == "sat" else "_sign")
