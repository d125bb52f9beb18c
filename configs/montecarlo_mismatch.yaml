# yaml-language-server: $schema=./study.schema.json
# Monte Carlo of model mismatch: 200 plants, each mass, inertia and link property drawn
# uniformly within +-10 % of the paper's value, while every controller keeps the nominal model.
# Run: pm3rrr sweep configs/montecarlo_mismatch.yaml   (about 800 runs)
name: montecarlo_mismatch
description: >
  Plant parameters drawn uniformly within +-10 % of the paper's (platform mass and inertia, link
  Young's modulus and density, motor-reducer inertia); the controllers' model stays at the nominal
  values (controller_model: nominal), so each sample is a controller facing a plant it does not know.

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
  random:
    samples: 200
    seed: 2026
    fields:
      plant.platform_mass_kg: {distribution: uniform, spread: 0.10}
      plant.platform_inertia_kg_m2: {distribution: uniform, spread: 0.10}
      plant.youngs_modulus_pa: {distribution: uniform, spread: 0.10}
      plant.density_kg_m3: {distribution: uniform, spread: 0.10}
      plant.motor_reducer_inertia_kg_m2: {distribution: uniform, spread: 0.10}
  controller_model: nominal
