# yaml-language-server: $schema=./study.schema.json
# How often does im lose to bs over the plants we might build? 10,000 plants, each mass, inertia and
# link property drawn uniformly within +-10 % of the paper's value (the fields montecarlo_mismatch.yaml
# draws), every controller keeping the nominal model, on the paper's move; bs, im, im_nc and im_4k (im
# with its observer slowed to eps1 = 0.0104, as configs/digital.yaml's 4 kHz board needs it).
# Run: pm3rrr sweep configs/montecarlo_10k.yaml  (40,000 runs; about 20 min on 2 cores), then
#      pm3rrr report results/montecarlo_10k
name: montecarlo_10k
description: >
  10,000 plants drawn uniformly within +-10 % of the paper's platform mass and inertia, link Young's
  modulus and density and motor-reducer inertia; the controllers' model stays at the nominal values
  (controller_model: nominal). bs, im, im_nc and im_4k on the paper's 30 mm move in 0.06 s.

plant:
  platform_radius_m: {value: 0.065, source: assumed}
  youngs_modulus_pa: {value: 2.06e+11, source: assumed}

controllers:
  - {name: bs, kind: bs, label: backstepping (rigid model)}
  - {name: im, kind: im, label: integral manifold (p = 2)}
  - {name: im_nc, kind: im, reproduction: false, stiffness_cancelling: false,
     label: integral manifold without the stiffness-cancelling term (ours)}
  - {name: im_4k, kind: im, reproduction: false, gains: {eps1: 0.0104},
     label: "integral manifold with the observer of a 4 kHz board (eps1 = 0.0104)"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im_nc, baseline: bs}
  - {better: im_4k, baseline: bs}

sweep:
  random:
    samples: 10000
    seed: 2026
    fields:
      plant.platform_mass_kg: {distribution: uniform, spread: 0.10}
      plant.platform_inertia_kg_m2: {distribution: uniform, spread: 0.10}
      plant.youngs_modulus_pa: {distribution: uniform, spread: 0.10}
      plant.density_kg_m3: {distribution: uniform, spread: 0.10}
      plant.motor_reducer_inertia_kg_m2: {distribution: uniform, spread: 0.10}
  controller_model: nominal
  max_runs: 40000
