# yaml-language-server: $schema=./study.schema.json
# The epsilon margin: per variant, the softest links (smallest stiffness scale, largest epsilon)
# at which the closed loop is still stable in the time domain: after the move, the envelope of the
# elastic translation does not grow from the first window of 0.1 s to the last (0.1 s is longer
# than the period of the slowest elastic mode near every variant's margin). `pm3rrr analyze` gives
# the same margin for the linearized loop, and the paper's bound (eq. 69) beside it.
# Run: pm3rrr sweep configs/margin_epsilon.yaml
name: margin_epsilon
description: >
  Bisection of plant.stiffness_scale between 1 (the paper's links, epsilon = 0.48) and 0.01
  (epsilon = 4.8) on a log scale, to 5 %, for bs, sp, im and im_nc, each run 0.4 s after the move
  (four windows of 0.1 s). A run that does not solve fails the criterion; the solver-step limit keeps
  a diverging run short (probes have no wall-time limit, so the margin does not depend on the load).

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

simulation:
  t_stop_s: 0.46

limits:
  max_solver_steps: 20000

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
    criterion: {kind: window_growth, window_s: 0.1, growth_factor: 1.0}
    scale: log
    tolerance: 0.05
