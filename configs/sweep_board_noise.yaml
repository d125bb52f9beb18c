# yaml-language-server: $schema=./study.schema.json
# The metrics against the strain-gauge noise, 0 to 1 % of the largest curvature of the paper's runs
# (0.23 1/m), on a 40 kHz board with ideal encoders. Run: pm3rrr sweep configs/sweep_board_noise.yaml
name: sweep_board_noise
description: >
  implementation.gauges.noise_rms_per_m from 0 to 2.3e-3 1/m in 6 steps, for bs, sp, im, im_nc and
  im_4k, each run with the same noise seed.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp, kind: sp, label: singular perturbation (p = 0)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: integral manifold without the stiffness-cancelling term (ours)}
  - {name: im_4k, kind: im, reproduction: false, observer_discretization: tustin, gains: {eps1: 0.0104},
     label: "integral manifold for a 4 kHz board (Tustin observer, eps1 = 0.0104)"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}

implementation:
  sample_rate_hz: 40000
  noise_seed: 1
  gauges: {noise_rms_per_m: 0.0}

sweep:
  grid:
    implementation.gauges.noise_rms_per_m: {linspace: [0.0, 2.3e-3, 6]}
