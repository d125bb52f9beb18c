"""What `pm3rrr model info` and the report show about a plant: derived values, home pose, modes."""
from __future__ import annotations

import numpy as np

from .modal import natural_frequencies_hz
from .parameters import PlantParameters
from .plant import PlantModel


def model_info(params: PlantParameters) -> dict:
    """Derived parameters, the home pose and its motor angles, and the elastic-mode frequencies [Hz]."""
    plant = PlantModel(params)
    d = plant.derived
    home = d.home_pose
    return {
        "derived": d.summary(),
        "sources": dict(params.sources),
        "home_pose": {"x_m": home[0], "y_m": home[1], "phi_rad": home[2]},
        "home_motor_angles_deg": np.rad2deg(plant.kinematics.inverse_rigid(home)).tolist(),
        "home_condition_number": plant.kinematics.condition_number(home),
        "frequencies_motors_locked_hz": natural_frequencies_hz(plant, home, "locked").tolist(),
        "frequencies_motors_free_hz": natural_frequencies_hz(plant, home, "free").tolist(),
    }
