# yaml-language-server: $schema=./study.schema.json
# The fair comparison on a board: every variant that can be made to work on configs/digital.yaml's
# 4 kHz board, each tuned on that board (every trial a board run with its noise and quantization) to
# one objective under the 380 N m limit and a bound on the torque's high-frequency RMS, robust over
# 8 plants within +-10 % and 2 gauge-noise realizations each, then validated on 1000 held-out plants.
# Run: pm3rrr tune configs/tuned_board.yaml      (hours on 2 cores; the same command resumes)
name: tuned_board
description: >
  bs, sp and im with the observer by forward Euler, zero-order hold and Tustin, im_nc and im with a
  discrete Kalman observer, on configs/digital.yaml's board (4 kHz, one sample of delay, 17-bit
  encoders, filtered velocity, 1 micro-strain of gauge noise through a 24-bit ADC and a 1 kHz
  anti-alias filter, a 1 kHz current loop, 380 N m). Tuned: c1, c2 (all), K_f and the observer's
  speed (eps1, or the Kalman filter's process noise). Objective: mean tracking translation plus mean
  elastic translation over the move (eq. 72), averaged over 8 plants x 2 noise seeds; constraints on
  every one: peak torque <= 380 N m, the torque's RMS above 500 Hz <= 0.5 N m. The study's own gains
  (the "paper" column of tune.md) are the paper's with eps1 = 0.0104 (im_4k's), since the paper's
  eps1 = 1e-3 loses stability at 4 kHz.

plant:
  platform_radius_m: {value: 0.065, source: assumed, note: calibrated to the paper's bs vibration}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed, note: steel}

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp_euler, kind: sp, reproduction: false, observer_discretization: euler, gains: {eps1: 0.0104},
     label: "sp, observer by forward Euler"}
  - {name: sp, kind: sp, gains: {eps1: 0.0104}, label: "singular perturbation (p = 0), observer by zoh"}
  - {name: sp_tustin, kind: sp, reproduction: false, observer_discretization: tustin, gains: {eps1: 0.0104},
     label: "sp, observer by Tustin"}
  - {name: im_euler, kind: im, reproduction: false, observer_discretization: euler, gains: {eps1: 0.0104},
     label: "im, observer by forward Euler"}
  - {name: im, kind: im, gains: {eps1: 0.0104}, label: "integral manifold (p = 2), observer by zoh"}
  - {name: im_tustin, kind: im, reproduction: false, observer_discretization: tustin, gains: {eps1: 0.0104},
     label: "im, observer by Tustin"}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false, gains: {eps1: 0.0104},
     label: integral manifold without the stiffness-cancelling term (ours)}
  - {name: im_kalman, kind: im, reproduction: false, observer_discretization: kalman, kalman_process_noise: 4.0e+4,
     label: "im with a discrete Kalman observer"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}
  - {better: im_kalman, baseline: im_tustin}

implementation:
  sample_rate_hz: 4000
  delay_samples: 1
  observer_discretization: zoh
  noise_seed: 1
  encoder: {counts_per_rev: 131072}
  velocity: {estimate: filtered, cutoff_hz: 1000}
  gauges: {noise_rms_per_m: 4.0e-4, bias_per_m: 0.0, adc_bits: 24, full_scale_per_m: 0.8, anti_alias_hz: 1000}
  actuators: {torque_limit_nm: 380, current_loop_hz: 1000}

tune:
  gains:
    bs: &rigid
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
    sp_euler: &high_gain
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
      k_f: {low: 10, high: 400, scale: log}
      eps1: {low: 2.0e-3, high: 0.1, scale: log}
    sp: *high_gain
    sp_tustin: *high_gain
    im_euler: *high_gain
    im: *high_gain
    im_tustin: *high_gain
    im_nc: *high_gain
    im_kalman:
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
      k_f: {low: 10, high: 400, scale: log}
      kalman_process_noise: {low: 1.0e+2, high: 1.0e+8, scale: log}
  objectives:
    - {tracking_mean_translation_m: 1.0, elastic_mean_translation_m: 1.0}
  constraints:
    peak_torque_nm: 380.0
    metrics: {torque_hf_rms_motors_nm: 0.5}
  robust:
    samples: 8
    noise_seeds: 2
    seed: 2026
    statistic: mean
    controller_model: nominal
    fields:
      plant.platform_mass_kg: {distribution: uniform, spread: 0.10}
      plant.platform_inertia_kg_m2: {distribution: uniform, spread: 0.10}
      plant.youngs_modulus_pa: {distribution: uniform, spread: 0.10}
      plant.density_kg_m3: {distribution: uniform, spread: 0.10}
      plant.motor_reducer_inertia_kg_m2: {distribution: uniform, spread: 0.10}
  validate:
    samples: 1000
    seed: 7001
    percentile: 95
  sampler: tpe
  trials: 14
  seed: 2026
