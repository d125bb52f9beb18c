# yaml-language-server: $schema=./study.schema.json
# Stiffness sweep: the links' stiffness k_s scaled from 0.25 to 4 (epsilon = 0.48 / sqrt(scale)).
# Run: pm3rrr sweep configs/sweep_stiffness.yaml
name: sweep_stiffness
description: >
  Link stiffness scale 0.25-4 on a log scale (9 points; 1 is the paper's plant), so epsilon goes
  from 0.97 to 0.24. Softer links than the paper's are where the composite controller should matter.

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

sweep:
  grid:
    plant.stiffness_scale: {logspace: [0.25, 4.0, 9]}
