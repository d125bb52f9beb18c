"""What a controller board reads: its converters (encoder counts, ADC codes and their values), the
gauge noise generator and the velocity filter's pole.

The converters are split where a board's firmware starts: :func:`encoder_count` and :func:`adc_code`
are what the hardware gives (the simulated sensors), :func:`reading_value` is what the controller
computes from them (:mod:`.board`; the generated firmware runs the same expression).  Each
function works on CasADi SX (inside the board's compiled update, so the engine, an FMU's C and the
firmware compute the same numbers) and on numpy arrays (the tests' reference).

The gauge noise is drawn by the board itself, so a run, a sweep row and an FMU with the same seed
draw the same numbers: two MINSTD streams per gauge (x <- 48271 x mod (2^31 - 1), the multiplier of
C++'s ``std::minstd_rand``; exact in double precision, since 48271 (2^31 - 1) < 2^53) and the
Box-Muller transform of one draw of each, sqrt(-2 ln u1) cos(2 pi u2): a standard normal per
sample and gauge.  The streams' starts come from the study's ``noise_seed`` through numpy's
``SeedSequence`` (:func:`noise_streams`).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

MINSTD_MULTIPLIER = 48271.0
MINSTD_MODULUS = 2147483647.0  # 2^31 - 1
STREAMS_PER_GAUGE = 2  # Box-Muller: one uniform for the radius, one for the angle
GAUGES = 3


def _lib(x):
    return ca if isinstance(x, (ca.SX, ca.MX, ca.DM)) else np


def _symbolic(*values) -> bool:
    return any(isinstance(v, (ca.SX, ca.MX)) for v in values)


def _where(condition, yes, no):
    return ca.if_else(condition, yes, no) if _symbolic(condition, yes, no) else np.where(condition, yes, no)


def _positive(step):
    """``step`` where it is > 0, else 1 (a divisor that is safe on both branches)."""
    return _where(step > 0, step, 1.0) if _symbolic(step) else np.where(np.asarray(step, float) > 0, step, 1.0)


def encoder_count(value, step):
    """What an absolute encoder of resolution ``step`` gives for ``value``: the whole number of steps
    nearest to it (round half up), a count; ``step`` <= 0 (an exact encoder): ``value`` itself."""
    lib = ca if _symbolic(value, step) else np
    return _where(step > 0, lib.floor(value / _positive(step) + 0.5), value)


def adc_code(value, step, full_scale):
    """What a two's-complement ADC of step ``step`` over +-``full_scale`` gives for ``value``: the code
    nearest to value / step, clipped to [-full_scale / step, full_scale / step - 1]; ``step`` <= 0
    (no ADC): ``value`` itself."""
    lib, safe = (ca if _symbolic(value, step) else np), _positive(step)
    half = full_scale / safe
    return _where(step > 0, lib.fmin(lib.fmax(lib.floor(value / safe + 0.5), -half), half - 1), value)


def reading_value(reading, step):
    """A reading (an encoder count, an ADC code) in the measured quantity's unit: ``reading`` x
    ``step``; ``step`` <= 0: the reading is the value itself.  For the converter's own levels this is
    exactly the quantized value: count x step is one rounding of the level, the same as rounding
    to the level directly, and the ADC's clip levels -full_scale and full_scale - step are
    the codes -2^(bits-1) and 2^(bits-1) - 1 times the step (full_scale / step = 2^(bits-1))."""
    return _where(step > 0, _positive(step) * reading, reading)


def quantize(value, step):
    """``value`` rounded to the nearest multiple of ``step`` (round half up); ``step`` <= 0: unchanged.

    Levels are exact multiples of ``step``: ``quantize(v, s) / s`` is a whole number."""
    return reading_value(encoder_count(value, step), step)


def adc_reading(value, step, full_scale):
    """An ADC's reading of ``value``: quantized to ``step`` and clipped to its range
    [-full_scale, full_scale - step] (a two's-complement converter); ``step`` <= 0: no ADC."""
    return reading_value(adc_code(value, step, full_scale), step)


def minstd_next(state):
    """The next MINSTD state (a whole number in [1, 2^31 - 2], held as a double)."""
    lib = _lib(state)
    return lib.fmod(MINSTD_MULTIPLIER * state, MINSTD_MODULUS)


def gaussian(state_radius, state_angle):
    """A standard normal from two MINSTD states just drawn (Box-Muller, cosine branch)."""
    lib = _lib(state_radius)
    u1, u2 = state_radius / MINSTD_MODULUS, state_angle / MINSTD_MODULUS
    return lib.sqrt(-2.0 * lib.log(u1)) * lib.cos(2.0 * math.pi * u2)


def noise_streams(seed: int) -> np.ndarray:
    """The starts of the gauges' noise streams (radius streams of gauges 1..3, then their angle
    streams) from a study's ``noise_seed``: whole numbers in [1, 2^31 - 2]."""
    words = np.random.SeedSequence(seed).generate_state(STREAMS_PER_GAUGE * GAUGES, dtype=np.uint32)
    return (words.astype(np.float64) % (MINSTD_MODULUS - 1.0)) + 1.0


def gauge_noise(streams: np.ndarray, samples: int) -> np.ndarray:
    """The standard normals the board draws at ``samples`` instants from ``streams`` (numpy, the
    reference of the compiled generator): shape (samples, 3)."""
    state = np.asarray(streams, float).copy()
    out = np.empty((samples, GAUGES))
    for k in range(samples):
        state = minstd_next(state)
        out[k] = gaussian(state[:GAUGES], state[GAUGES:])
    return out


def velocity_filter_pole(cutoff_hz: float, period_s: float) -> float:
    """a = e^(-2 pi f_c T) of the board's velocity filter v_k = a v_k-1 + (1 - a) u_k: the
    continuous first-order low-pass's pole mapped exactly (z = e^(s T)), unit gain at rest."""
    return math.exp(-2.0 * math.pi * cutoff_hz * period_s)
