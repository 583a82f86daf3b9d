# Table 2's design at a fixed mass flow (Table 1's 5 kg/min) rather than the paper's fixed
# emission rate: the shots per second then follow the shot and nozzle diameters, as on a machine
# (solver/PHYSICS.md). Same factors, design, replicates and seed as studies/table2.yaml.
study:
  name: table2_massflow
  base:
    dimension: 2
    shots: 250
  factors:
    d:   {path: shot.diameter_mm,         levels: [0.5, 0.85, 1.18, 2, 3.35]}
    D:   {path: nozzle.diameter_mm,       levels: [6.4, 7.9, 9.5, 12.7, 15.9]}
    H:   {path: nozzle.standoff_mm,       levels: [60, 90, 120, 150, 180]}
    C_R: {path: plate.restitution,        levels: [0.1, 0.3, 0.5, 0.7, 0.9]}
    v_n: {path: nozzle.exit_velocity_m_s, levels: [7.78, 17.78, 27.78, 37.78, 47.78]}
  design: {type: orthogonal_array}
  replicates: 4
  seed: 2026
