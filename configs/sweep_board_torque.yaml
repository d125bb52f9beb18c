# yaml-language-server: $schema=./study.schema.json
# The metrics against the motors' torque limit, from 80 N m (above every variant's peak, 47-70 N m in
# the paper's runs) down to 10 N m, on a 40 kHz board with ideal sensors.
# Run: pm3rrr sweep configs/sweep_board_torque.yaml
name: sweep_board_torque
description: >
  implementation.actuators.torque_limit_nm from 80 N m to 10 N m in 8 steps, for bs, sp, im and
  im_nc; the time at the limit per motor is in runs.parquet (torque_saturated_fraction_motor1...).

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp, kind: sp, label: singular perturbation (p = 0)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: integral manifold without the stiffness-cancelling term (ours)}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}

implementation:
  sample_rate_hz: 40000
  actuators: {torque_limit_nm: 80}

sweep:
  grid:
    implementation.actuators.torque_limit_nm: {linspace: [80, 10, 8]}
