# One factor at a time around the reference scene (Table 1), each swept over its Table 2 levels:
# the paper's Figs. 6-10. The dataset's `sweep` coordinate names the factor each point sweeps.
study:
  name: table2_oat
  base:
    dimension: 2
    shots: 250
    nozzle: {rate_shots_s: 1951.5}   # the reference scene's rate, as in table2.yaml
  factors:
    d:   {path: shot.diameter_mm,         levels: [0.5, 0.85, 1.18, 2, 3.35]}
    D:   {path: nozzle.diameter_mm,       levels: [6.4, 7.9, 9.5, 12.7, 15.9]}
    H:   {path: nozzle.standoff_mm,       levels: [60, 90, 120, 150, 180]}
    C_R: {path: plate.restitution,        levels: [0.1, 0.3, 0.5, 0.7, 0.9]}
    v_n: {path: nozzle.exit_velocity_m_s, levels: [7.78, 17.78, 27.78, 37.78, 47.78]}
  design: {type: one_at_a_time}
  replicates: 4
  seed: 2026
