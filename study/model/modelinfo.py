"""What `pm3rrr model info` and the report show about a plant: derived values, home pose, modes."""

from __future__ import annotations

import numpy as np

from .beam import euler_bernoulli_frequencies_hz, ritz_link_frequencies_hz
from .modal import natural_frequencies_hz
from .parameters import PlantParameters
from .plant import PlantModel, plant_description


def model_info(params: PlantParameters) -> dict:
    """Derived parameters, the plant's structure, the home pose and its motor angles, the elastic-mode
    frequencies [Hz] (3 per mode and link), and one link alone, clamped, against Euler-Bernoulli."""
    plant = PlantModel(params)
    d = plant.derived
    home = d.home_pose
    n = params.modes_per_link
    return {
        "derived": d.summary(),
        "structure": {
            "modes_per_link": n,
            "foreshortening": params.foreshortening,
            "description": plant_description(params),
        },
        "clamped_link_hz": {
            "ritz": ritz_link_frequencies_hz(params, n).tolist(),
            "euler_bernoulli": euler_bernoulli_frequencies_hz(params, n).tolist(),
        },
        "sources": dict(params.sources),
        "home_pose": {"x_m": home[0], "y_m": home[1], "phi_rad": home[2]},
        "home_motor_angles_deg": np.rad2deg(plant.kinematics.inverse_rigid(home)).tolist(),
        "home_condition_number": plant.kinematics.condition_number(home),
        "frequencies_motors_locked_hz": natural_frequencies_hz(plant, home, "locked").tolist(),
        "frequencies_motors_free_hz": natural_frequencies_hz(plant, home, "free").tolist(),
    }
