# yaml-language-server: $schema=./study.schema.json
# The sample rate each controller needs: per variant and per observer discretization, the lowest
# rate at which the paper's gains still give metrics within 10 % of the continuous run's.
# Ideal sensors and no delay, so the rate alone is measured. Run: pm3rrr sweep configs/margin_rate.yaml
name: margin_rate
description: >
  Bisection of implementation.sample_rate_hz between 400 kHz and 500 Hz on a log scale, to 5 %,
  for bs, sp, im and im_nc with the observer discretized exactly (zoh), and sp and im with forward
  Euler and Tustin. Criterion: t_M, v_m, max |e_x| and max |v_x| within 10 % of the variant's
  continuous run.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

limits:
  max_solver_steps: 200000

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

implementation:
  sample_rate_hz: 10000
  observer_discretization: zoh

sweep:
  margin:
    field: implementation.sample_rate_hz
    passes_at: 400000
    fails_at: 500
    criterion: {kind: near_continuous, tolerance: 0.1}
    scale: log
    tolerance: 0.05
