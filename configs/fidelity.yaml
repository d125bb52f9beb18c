# yaml-language-server: $schema=./study.schema.json
# The paper's four controllers on richer plants than their one-mode design model (docs/fidelity.md):
# 1, 2 and 3 assumed modes per active link, each with and without foreshortening. Run it with
# `pm3rrr fidelity configs/fidelity.yaml`; the plant parameters, trajectory and solver are the paper's.
name: fidelity
description: >
  The paper's move (30 mm in 0.06 s, then 0.04 s settling) with bs, sp, im and im_nc on plants with more
  assumed modes per link and with the links' foreshortening: which of the paper's claims survive a plant
  richer than the controllers' model.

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

limits:
  max_wall_time_s: 3600   # im on the three-mode plants takes over 600 s on a busy 2-core machine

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

plants:
  - {name: modes1, modes_per_link: 1, foreshortening: false, label: "the paper's plant: 1 mode per link"}
  - {name: modes1_fs, modes_per_link: 1, foreshortening: true, label: "1 mode per link, foreshortening"}
  - {name: modes2, modes_per_link: 2, foreshortening: false, label: "2 modes per link"}
  - {name: modes2_fs, modes_per_link: 2, foreshortening: true, label: "2 modes per link, foreshortening"}
  - {name: modes3, modes_per_link: 3, foreshortening: false, label: "3 modes per link"}
  - {name: modes3_fs, modes_per_link: 3, foreshortening: true, label: "3 modes per link, foreshortening"}

comparisons:
  - {better: im, baseline: bs}
  - {better: im, baseline: sp}
  - {better: sp, baseline: bs}
  - {better: im_nc, baseline: bs}
