# yaml-language-server: $schema=./study.schema.json
# The gauge noise the Kalman observer tolerates, against the high-gain observer's: configs/margin_noise.yaml's
# board and criterion (40 kHz, ideal encoders, no delay; t_M, v_m, max |e_x|, max |v_x| within 10 % of the
# continuous run) with im and sp observed by a discrete Kalman filter, designed at each probe for
# that probe's noise. Run: pm3rrr sweep configs/margin_noise_kalman.yaml
name: margin_noise_kalman
description: >
  Bisection of implementation.gauges.noise_rms_per_m between 1e-7 1/m and 2.3e-2 1/m on a log scale,
  to 5 %, for im (the paper's high-gain observer, zoh), im_4k (configs/digital.yaml's slowed Tustin
  observer), im_kalman and sp_kalman (the steady-state Kalman filter of eq. 39's model, process noise
  4e4 N m/s^3, its gain from each probe's noise). Criterion: near_continuous, 10 %.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

controllers:
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_4k, kind: im, reproduction: false, observer_discretization: tustin, gains: {eps1: 0.0104},
     label: "integral manifold for a 4 kHz board (Tustin observer, eps1 = 0.0104)"}
  - {name: im_kalman, kind: im, reproduction: false, observer_discretization: kalman,
     label: "im with a discrete Kalman observer"}
  - {name: sp_kalman, kind: sp, reproduction: false, observer_discretization: kalman,
     label: "sp with a discrete Kalman observer"}

implementation:
  sample_rate_hz: 40000
  noise_seed: 1
  gauges: {noise_rms_per_m: 1.0e-7}

sweep:
  margin:
    field: implementation.gauges.noise_rms_per_m
    passes_at: 1.0e-7
    fails_at: 2.3e-2
    criterion: {kind: near_continuous, tolerance: 0.1}
    scale: log
    tolerance: 0.05
