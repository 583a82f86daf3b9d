# Variance-based sensitivity over Table 2's ranges: SALib's Saltelli-Sobol sample over the
# factors' bounds (the levels' extremes), N (k + 2) = 64 x 7 = 448 runs without second-order
# indices. Sobol indices need many runs: shots are fewer than the paper's 250 to keep it short.
study:
  name: table2_sobol
  base:
    dimension: 2
    shots: 100
    nozzle: {rate_shots_s: 1951.5}   # the reference scene's rate, as in table2.yaml
  factors:
    d:   {path: shot.diameter_mm,         bounds: [0.5, 3.35]}
    D:   {path: nozzle.diameter_mm,       bounds: [6.4, 15.9]}
    H:   {path: nozzle.standoff_mm,       bounds: [60, 180]}
    C_R: {path: plate.restitution,        bounds: [0.1, 0.9]}
    v_n: {path: nozzle.exit_velocity_m_s, bounds: [7.78, 47.78]}
  design: {type: sobol, N: 64, calc_second_order: false}
  replicates: 1
  seed: 2026
