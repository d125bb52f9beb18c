"""How a master couples the plant and controller FMUs, and the communication steps the check tries.

Plain settings (no FMU library), so the command line states them in its options.
"""

#: the communication steps [s] `pm3rrr fmu check` co-simulates at
COSIM_STEPS_S = (1e-4, 5e-5, 1e-5)
#: how the master couples the FMUs (see cosim.cosimulate):
#:   hold                 zero-order hold of every signal (the simplest importer)
#:   sensor_derivatives   the plant's exact sensor derivatives go to the controller (FMI input
#:                        derivatives), the torque is held
#:   extrapolated_torque  as sensor_derivatives, and the torque is extrapolated linearly from its
#:                        last two communication points
COUPLINGS = {
    "hold": {"input_derivatives": False, "torque_extrapolation": False},
    "sensor_derivatives": {"input_derivatives": True, "torque_extrapolation": False},
    "extrapolated_torque": {"input_derivatives": True, "torque_extrapolation": True},
}
DEFAULT_COUPLINGS = ("sensor_derivatives", "extrapolated_torque")
