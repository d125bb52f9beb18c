# yaml-language-server: $schema=./study.schema.json
# The paper's controllers on a realistic controller board: sampled, delayed, quantized, noisy and
# torque-limited (docs/board.md says what each number means). Run: pm3rrr run configs/digital.yaml
name: digital
description: >
  bs, sp, im and im_nc of the paper's study on an EtherCAT-class servo drive at 4 kHz with one sample
  of computation delay, 17-bit motor encoders, the joint rate from the encoder, strain-gauge bridges
  with a 24-bit ADC and 1 micro-strain of noise, a 1 kHz current loop and the motors' peak torque as
  the limit; plus im_4k, the integral-manifold controller with its observer slowed for this rate.

plant:
  platform_radius_m:           {value: 0.065, source: assumed, note: calibrated to the paper's bs vibration}
  youngs_modulus_pa:           {value: 2.06e+11, source: assumed, note: steel}

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp, kind: sp, label: singular perturbation (p = 0)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: integral manifold without the stiffness-cancelling term (ours)}
  # for a standard board: the observer by Tustin's rule (it uses the sample of the same instant, where
  # the exact zero-order-hold form predicts from the last one) and slowed until its poles,
  # -20 / (eps eps1), satisfy |lambda| T <= 1 at 4 kHz: eps1 = 20 T / eps = 0.0104 (eq. 57 bounds eps1
  # from above by constants the paper does not give, so it cannot set this number)
  - {name: im_4k, kind: im, reproduction: false, observer_discretization: tustin, gains: {eps1: 0.0104},
     label: "integral manifold for a 4 kHz board (Tustin observer, eps1 = 0.0104)"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}
  - {better: sp, baseline: bs}
  - {better: im_4k, baseline: bs}
  - {better: im_4k, baseline: im}

implementation:
  # EtherCAT servo drives run their cyclic synchronous torque mode at 1-8 kHz; 4 kHz (250 us) is a
  # common setting, and a controller that computes at k sends its torque in the next frame
  sample_rate_hz: 4000
  delay_samples: 1
  observer_discretization: zoh
  noise_seed: 1
  encoder:
    counts_per_rev: 131072        # 17 bits per motor revolution, at the motor shaft (x 20 at the joint)
  velocity:
    estimate: filtered            # backward difference of the encoder angle, first-order low-pass
    cutoff_hz: 1000
  gauges:
    # bending strain at the surface = curvature x half the 5 mm thickness, so 1 micro-strain is
    # 4e-4 1/m; a quarter-bridge amplifier has about 1 micro-strain RMS of noise at this bandwidth
    noise_rms_per_m: 4.0e-4
    bias_per_m: 0.0
    adc_bits: 24                  # a 24-bit bridge ADC
    full_scale_per_m: 0.8         # +-2000 micro-strain, a usual range of a steel strain gauge
    anti_alias_hz: 1000           # first-order analog filter below the 2 kHz Nyquist frequency
  actuators:
    # a 2 kW AC servo motor class (rotor and gearhead inertia of the order of J_mg = 284.1 kg mm^2)
    # has a peak torque of about 19 N m; times the reduction ratio 20 at the joint
    torque_limit_nm: 380
    current_loop_hz: 1000         # the drive's current loop, first order
