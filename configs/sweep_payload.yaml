# yaml-language-server: $schema=./study.schema.json
# Payload sweep: the paper's study (configs/paper.yaml) with the platform mass from 0.25 to 1.0 kg
# (the paper's 0.5 kg is the third point). Run: pm3rrr sweep configs/sweep_payload.yaml
name: sweep_payload
description: >
  Platform mass 0.25-1.0 kg in 7 steps; the paper's plant, move and controllers otherwise. The
  controllers' model follows the plant (each controller knows the payload).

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
    plant.platform_mass_kg: {linspace: [0.25, 1.0, 7]}
