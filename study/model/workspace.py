"""Limits of the workspace a study may use (no CasADi: the study loader reads them).

The pose bounds are those of any study's poses and of the FMUs' pose parameters alike.
"""

import math
from typing import Annotated

from pydantic import Field

#: the largest acceptable condition number of dtheta/deta (the rotation column scaled by the platform
#: radius) along a trajectory: a study's default ``condition_limit``, the kinematics' too
DEFAULT_CONDITION_LIMIT = 1e3

_X = Annotated[float, Field(ge=-10.0, le=10.0)]
_PHI = Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi)]
_DX = Annotated[float, Field(ge=-20.0, le=20.0)]
_DPHI = Annotated[float, Field(ge=-4 * math.pi, le=4 * math.pi)]
#: a planar pose (x m, y m, phi rad), and a move between two such poses
Pose = tuple[_X, _X, _PHI]
Move = tuple[_DX, _DX, _DPHI]
POSE_UNITS = ("m", "m", "rad")
