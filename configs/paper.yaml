# yaml-language-server: $schema=./study.schema.json
# The paper's study (section 8): bs, sp and im on the flexible 3RRR, plus our im_nc.
# Units are SI; each name ends in its unit. `source: assumed` marks values the
# paper does not publish (SPEC section 1 says how they were calibrated).
name: paper
description: >
  Reproduction of section 8 of "Trajectory tracking control of parallel manipulator with
  integral manifold and observer": a 30 mm rest-to-rest move in 0.06 s, then 0.04 s settling.

plant:
  base_side_m:                 {value: 0.375, source: paper, note: "start pose is the base centroid"}
  platform_radius_m:           {value: 0.065, source: assumed, note: calibrated to the paper's bs vibration}
  platform_joint_angles_deg:   {value: [210.0, 330.0, 90.0], source: assumed}
  active_length_m:             {value: 0.20, source: assumed}
  passive_length_m:            {value: 0.20, source: assumed}
  section_height_m:            {value: 0.030, source: paper}
  section_thickness_m:         {value: 0.005, source: paper}
  youngs_modulus_pa:           {value: 2.06e+11, source: assumed, note: steel}
  density_kg_m3:               {value: 7850.0, source: assumed, note: steel}
  motor_reducer_inertia_kg_m2: {value: 2.841e-4, source: paper, note: "284.1 kg mm^2, motor side"}
  reduction_ratio:             {value: 20.0, source: paper}
  platform_mass_kg:            {value: 0.5, source: assumed}
  platform_inertia_kg_m2:      {value: 6.25e-4, source: assumed}
  working_mode:                {value: [1, 1, 1], source: assumed}
  structural_damping_ratio:    {value: 0.0, source: paper, note: the paper models no damping}
  joint_friction_nm_s_per_rad: {value: 0.0, source: paper, note: the paper models no friction}

trajectory:
  kind: poly9
  start: [0.1875, 0.10825317547305482, 0.0]   # (187.5, 187.5/sqrt(3)) mm, 0 rad
  displacement: [0.030, 0.0, 0.0]             # A0 = 30 mm along x
  duration_s: 0.06                            # t_d

simulation:
  t_stop_s: 0.10
  output_step_s: 1.0e-4
  method: radau5                   # compiled adaptive Radau IIA (scipy's Radau where not compiled)
  rtol: 1.0e-6
  atol_scale: 1.0e-6

controllers:
  - name: bs
    kind: bs
    label: backstepping (rigid model)
  - name: sp
    kind: sp
    label: singular perturbation (p = 0)
  - name: im
    kind: im
    label: integral manifold (p = 2)
  - name: im_nc
    kind: im
    label: integral manifold without the stiffness-cancelling term (ours)
    reproduction: false
    stiffness_cancelling: false

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}
  - {better: sp, baseline: bs}
  - {better: im_nc, baseline: bs}
