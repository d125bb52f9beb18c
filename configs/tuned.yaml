# yaml-language-server: $schema=./study.schema.json
# The fair comparison: bs, sp, im and im_nc each tuned on the same objective under the same torque
# budget, robust over plants within +-10 %, then compared at the tuned gains with the paper's.
# Run: pm3rrr tune configs/tuned.yaml        (a few minutes on 2 cores; the same command resumes)
name: tuned
description: >
  The paper's study (plant, move, controllers) with each variant's backstepping gains c1, c2 and, for
  the fast-control kinds, the sliding gain K_f tuned by optuna's TPE to the smallest mean tracking
  translation plus mean elastic translation over the move (eq. 72), averaged over 6 plants drawn
  within +-10 % (platform mass and inertia, Young's modulus, density, motor-reducer inertia; the
  controllers keep the nominal model), with every joint's peak torque at most 70 N m on every plant (bs needs 66 N m for the move at any gains).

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

tune:
  gains:
    bs:
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
    sp:
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
      k_f: {low: 10, high: 400, scale: log}
    im:
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
      k_f: {low: 10, high: 400, scale: log}
    im_nc:
      c1: {low: 10, high: 250, scale: log}
      c2: {low: 10, high: 250, scale: log}
      k_f: {low: 10, high: 400, scale: log}
  objectives:
    - {tracking_mean_translation_m: 1.0, elastic_mean_translation_m: 1.0}
  constraints: {peak_torque_nm: 70.0}
  robust:
    samples: 6
    seed: 2026
    statistic: mean
    controller_model: nominal
    fields:
      plant.platform_mass_kg: {distribution: uniform, spread: 0.10}
      plant.platform_inertia_kg_m2: {distribution: uniform, spread: 0.10}
      plant.youngs_modulus_pa: {distribution: uniform, spread: 0.10}
      plant.density_kg_m3: {distribution: uniform, spread: 0.10}
      plant.motor_reducer_inertia_kg_m2: {distribution: uniform, spread: 0.10}
  sampler: tpe
  trials: 30
  seed: 2026
