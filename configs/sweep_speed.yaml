# yaml-language-server: $schema=./study.schema.json
# Speed sweep: the 30 mm move in t_d = 0.04 ... 0.12 s (the paper's 0.06 s is the third point),
# each followed by at least 0.04 s of settling. Run: pm3rrr sweep configs/sweep_speed.yaml
name: sweep_speed
description: >
  Move time t_d from 0.04 s to 0.12 s in 9 steps of 0.01 s. The horizon is 0.16 s for every point
  (0.04 s of settling after the slowest move), so the residual metrics cover different settling
  windows: compare the move metrics (max over [0, t_d], mean, value at t_d) across points.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

simulation:
  t_stop_s: 0.16

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp, kind: sp, label: singular perturbation (p = 0)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: integral manifold without the stiffness-cancelling term (ours)}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}

sweep:
  grid:
    trajectory.duration_s: {linspace: [0.04, 0.12, 9]}
