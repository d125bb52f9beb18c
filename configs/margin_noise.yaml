# yaml-language-server: $schema=./study.schema.json
# The gauge noise each controller tolerates: per variant, the highest RMS of white strain-gauge noise
# at which its metrics stay within 10 % of its continuous run. The board runs at 40 kHz with ideal
# encoders and no delay, a rate at which every variant meets the criterion without noise
# (configs/margin_rate.yaml), so the noise alone is measured. Run: pm3rrr sweep configs/margin_noise.yaml
name: margin_noise
description: >
  Bisection of implementation.gauges.noise_rms_per_m between 1e-7 1/m and 2.3e-2 1/m (10 % of the
  largest curvature of the paper's runs, 0.23 1/m of bs) on a log scale, to 5 %, for bs, sp, im,
  im_nc and im_4k (the observer of configs/digital.yaml's standard board). Criterion: t_M, v_m,
  max |e_x| and max |v_x| within 10 % of the variant's continuous run.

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
