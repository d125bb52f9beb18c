"""Small symbolic helpers shared by the SX and MX builders."""

from __future__ import annotations

import casadi as ca


def solve(a, b):
    """a \\ b for SX or MX; in MX by symbolic QR, so an MX graph still expands to SX (and C)."""
    return ca.solve(a, b, "symbolicqr") if isinstance(a, ca.MX) or isinstance(b, ca.MX) else ca.solve(a, b)
