# yaml-language-server: $schema=./study.schema.json
# The epsilon margin: per variant, the softest links (smallest stiffness scale, largest epsilon)
# at which the elastic displacement after the move stays within twice its maximum during the
# move. The numerical counterpart of the paper's bound on epsilon (its eq. 69).
# Run: pm3rrr sweep configs/margin_epsilon.yaml
name: margin_epsilon
description: >
  Bisection of plant.stiffness_scale between 1 (the paper's links, epsilon = 0.48) and 0.01
  (epsilon = 4.8) on a log scale, to 5 %, for bs, sp, im and im_nc. A run that does not solve
  fails the criterion; the limits keep a diverging run short.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

limits:
  max_solver_steps: 20000
  max_wall_time_s: 60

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
  margin:
    field: plant.stiffness_scale
    passes_at: 1.0
    fails_at: 0.01
    criterion: {kind: elastic_growth, growth_factor: 2.0}
    scale: log
    tolerance: 0.05
