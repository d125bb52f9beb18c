# yaml-language-server: $schema=./study.schema.json
# Ablations of the paper's study (SPEC 4): each variant changes one thing of `im` or `sp`.
# Same plant, trajectory and solver as configs/paper.yaml.
name: ablations
description: >
  One-change ablations of the composite controller: observer off (X_f2 from the true mdot),
  sign instead of sat, without the stiffness-cancelling term, eps^2 doubled, and a controller
  model whose platform is 20 % heavier than the plant's.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: sp, kind: sp, label: singular perturbation (p = 0)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_no_observer, kind: im, reproduction: false, observer: false,
     label: "im, X_f2 from the true curvature rate"}
  - {name: im_sign, kind: im, reproduction: false, switching: sign, label: "im, sign() instead of sat()"}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: "im without the stiffness-cancelling term"}
  - {name: sp_nc, kind: sp, reproduction: false, stiffness_cancelling: false,
     label: "sp without the stiffness-cancelling term"}
  - {name: im_eps2x, kind: im, reproduction: false, epsilon_sq_scale: 2.0, label: "im, eps^2 = 2 / k_s"}
  - {name: im_heavy_model, kind: im, reproduction: false, model_mismatch: {platform_mass_kg: 0.6},
     label: "im, controller model's platform 20 % heavier"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im_no_observer, baseline: im}
  - {better: im_sign, baseline: im}
  - {better: im_nc, baseline: im}
  - {better: sp_nc, baseline: sp}
  - {better: im_eps2x, baseline: im}
  - {better: im_heavy_model, baseline: im}
