# yaml-language-server: $schema=./study.schema.json
# The metrics against the sample rate, 1 to 100 kHz, per variant and per observer discretization,
# ideal sensors and no delay. Run: pm3rrr sweep configs/sweep_board_rate.yaml
name: sweep_board_rate
description: >
  implementation.sample_rate_hz from 1 kHz to 100 kHz in 11 steps on a log scale, for bs, sp, im and
  im_nc (observer zoh) and sp and im with forward-Euler and Tustin observers. A run whose sampled loop
  diverges fails and is recorded with its reason (the Euler observer below about 20 kHz).

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

limits:
  max_solver_steps: 200000
  max_wall_time_s: 120

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp, kind: sp, label: singular perturbation (p = 0)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: integral manifold without the stiffness-cancelling term (ours)}
  - {name: sp_euler, kind: sp, reproduction: false, observer_discretization: euler,
     label: "sp, observer by forward Euler"}
  - {name: sp_tustin, kind: sp, reproduction: false, observer_discretization: tustin,
     label: "sp, observer by Tustin"}
  - {name: im_euler, kind: im, reproduction: false, observer_discretization: euler,
     label: "im, observer by forward Euler"}
  - {name: im_tustin, kind: im, reproduction: false, observer_discretization: tustin,
     label: "im, observer by Tustin"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}

implementation:
  sample_rate_hz: 10000

sweep:
  grid:
    implementation.sample_rate_hz: {logspace: [1000, 100000, 11]}
