"""The ``implementation:`` section of a study file: the controllers on a controller board.

Absent, every controller runs in continuous time with perfect sensors and unlimited torque (the
paper's setting; such a study's hash and results are unchanged).  Given, each controller runs at
the instants k T, T = 1 / ``sample_rate_hz``, on sampled, quantized and noisy measurements, and its
torque is held between the instants (docs/board.md):

* ``encoder``: motor encoders at the motor shaft, before the gear (the joint angle's resolution is
  2 pi / (counts_per_rev x plant.reduction_ratio));
* ``velocity``: the joint rate ``ideal`` (sampled from the plant), by backward ``difference`` of the
  encoder angle, or that difference through a first-order low-pass (``filtered``, ``cutoff_hz``);
* ``gauges``: the strain gauges' white noise (RMS, in the curvature's unit 1/m), bias, ADC bits over
  +-``full_scale_per_m`` and an optional first-order analog anti-alias filter;
* ``actuators``: a torque limit per joint and a first-order current-loop lag;
* ``observer_discretization``: how the high-gain observer (eq. 39) is advanced from one instant to
  the next (forward ``euler``, exact zero-order hold ``zoh``, ``tustin``), or ``kalman``: in its
  place the steady-state discrete Kalman filter of the same model, its gain from the gauges' stated
  noise (docs/controllers.md); a controller may set its own (``controllers[..].observer_discretization``).

Every field is a number a sweep can vary (``implementation.sample_rate_hz``,
``implementation.gauges.noise_rms_per_m`` ...) except the discretization and the velocity estimate.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator
from pydantic_core import PydanticCustomError

from pm3rrr.study.model.record import StudyRecord

MAX_SAMPLE_RATE_HZ = 1e7  # 0.1 us: far above any board; the samples per run are bounded by limits too
Discretization = Literal["euler", "zoh", "tustin", "kalman"]
DISCRETIZATIONS: tuple[str, ...] = ("euler", "zoh", "tustin", "kalman")
VELOCITY_ESTIMATES: tuple[str, ...] = ("ideal", "difference", "filtered")


def _error(field: str, problem: str, fix: str) -> PydanticCustomError:
    return PydanticCustomError(
        "study_rule", "{field}: {problem}. Fix: {fix}", {"field": field, "problem": problem, "fix": fix}
    )


class EncoderSpec(StudyRecord):
    """An encoder on each motor shaft (before the gear)."""

    counts_per_rev: int | None = Field(
        None,
        ge=2,
        le=2**40,
        description="counts per motor revolution (e.g. 131072 for 17 bits); absent: the exact angle",
    )


class VelocitySpec(StudyRecord):
    """How the board gets the joint rate theta_dot [rad/s]."""

    estimate: Literal["ideal", "difference", "filtered"] = Field(
        "ideal",
        description="ideal: the plant's rate, sampled; difference: (theta_k - theta_k-1) / T of the encoder "
        "angle; filtered: that difference through a first-order low-pass of cutoff_hz (exact discretization)",
    )
    cutoff_hz: float | None = Field(None, gt=0, le=1e9, description="filtered: the low-pass cutoff [Hz]")

    @model_validator(mode="after")
    def _cutoff_for_filtered(self) -> VelocitySpec:
        if self.estimate == "filtered" and self.cutoff_hz is None:
            raise _error("cutoff_hz", "estimate filtered needs its cutoff", "add cutoff_hz, e.g. 1000")
        if self.estimate != "filtered" and self.cutoff_hz is not None:
            raise _error("cutoff_hz", f"is read only by estimate filtered, not {self.estimate}", "remove cutoff_hz")
        return self


class GaugeSpec(StudyRecord):
    """The strain-gauge chain of each active link: (anti-alias filter) -> + bias + noise -> ADC."""

    noise_rms_per_m: float = Field(
        0.0, ge=0, le=1e3, description="white noise added at each sample, RMS in the curvature's unit [1/m]"
    )
    bias_per_m: float = Field(0.0, ge=-1e3, le=1e3, description="constant offset of the reading [1/m]")
    adc_bits: int | None = Field(
        None, ge=2, le=32, description="ADC resolution over +-full_scale_per_m (absent: no quantization)"
    )
    full_scale_per_m: float | None = Field(
        None, gt=0, le=1e3, description="the ADC's range +-full_scale [1/m]; readings beyond it clip"
    )
    anti_alias_hz: float | None = Field(
        None, gt=0, le=1e9, description="cutoff of a first-order analog anti-alias filter [Hz] (absent: none)"
    )

    @property
    def adc_step_per_m(self) -> float:
        """The ADC's step 2 full_scale / 2^bits [1/m] (0: no ADC)."""
        return 0.0 if self.adc_bits is None else 2.0 * float(self.full_scale_per_m or 0.0) / 2**self.adc_bits

    @model_validator(mode="after")
    def _adc_has_range(self) -> GaugeSpec:
        if (self.adc_bits is None) != (self.full_scale_per_m is None):
            given, missing = (
                ("adc_bits", "full_scale_per_m") if self.full_scale_per_m is None else ("full_scale_per_m", "adc_bits")
            )
            raise _error(missing, f"{given} is given without {missing}", f"give both {given} and {missing}, or neither")
        return self


class ActuatorSpec(StudyRecord):
    """The drives: a torque limit per joint and the current loop's lag."""

    torque_limit_nm: float | None = Field(
        None, gt=0, le=1e6, description="|torque command| at most this per joint [N m] (absent: no limit)"
    )
    current_loop_hz: float | None = Field(
        None, gt=0, le=1e9, description="bandwidth of a first-order current (torque) loop [Hz] (absent: ideal)"
    )


class ImplementationSpec(StudyRecord):
    """The controllers on a controller board (docs/board.md)."""

    sample_rate_hz: float = Field(
        gt=0, le=MAX_SAMPLE_RATE_HZ, description="the controller's rate 1/T [Hz]: samples, computes and holds at k T"
    )
    delay_samples: Literal[0, 1] = Field(
        0, description="the torque computed from the samples at k is applied at k (0) or at k + 1 (1)"
    )
    observer_discretization: Discretization = Field(
        "zoh",
        description="the high-gain observer from one instant to the next: euler, zoh (exact) or tustin; "
        "kalman: a steady-state Kalman filter of the same model in its place, its gain from the gauge noise",
    )
    noise_seed: int = Field(0, ge=0, le=2**63 - 1, description="seed of the gauge noise (same seed, same run)")
    encoder: EncoderSpec = Field(default_factory=EncoderSpec)
    velocity: VelocitySpec = Field(default_factory=VelocitySpec)
    gauges: GaugeSpec = Field(default_factory=GaugeSpec)
    actuators: ActuatorSpec = Field(default_factory=ActuatorSpec)

    def measurement_variance_per_m2(self) -> float:
        """The variance of one gauge sample [1/m^2]: the white noise's RMS squared plus the ADC's
        quantization, step^2 / 12 (the measurement noise a Kalman observer is designed for)."""
        return self.gauges.noise_rms_per_m**2 + self.gauges.adc_step_per_m**2 / 12.0

    @property
    def sample_period_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    def samples_in(self, t_stop_s: float) -> int:
        """The sample instants in [0, t_stop_s]."""
        return int(t_stop_s * self.sample_rate_hz + 1e-9) + 1
