# The paper's reference scene (Table 1) as a full 3D round jet, with every default written
# out so a reader sees the whole scene, and the outputs Figs. 3-5 need switched on.
# Run it with:  peen-doe simulate studies/reference3d.yaml
# (writes results/reference3d/: Figs. 2-5 as PNGs and metrics.json).
scene:
  dimension: 3            # the full round jet (2: the planar section)
  shots: 250              # shots emitted by the nozzle
  seed: 1                 # seed of the nozzle sampling
  shot:
    diameter_mm: 1.18
    density_kg_m3: 7850.0   # steel
  nozzle:
    diameter_mm: 9.5
    standoff_mm: 120.0      # nozzle exit to plate
    exit_velocity_m_s: 28.0 # mean shot speed over the exit
    opening_angle_deg: 45.0
    mass_flow_kg_min: 5.0   # sets the emission rate (all of it in 3D)
    rate_shots_s: null      # a number here replaces the mass flow
    spread_edge_deg: null   # std of the direction at the exit edge; null: opening angle / 4
    divergence_edge_deg: 0.0
    speed_jitter: 0.0       # relative Gaussian jitter of the shot speed
  plate:
    restitution: 0.5
    half_width_mm: 100.0
    rest_speed_m_s: 0.05    # rebound speed below which a shot rests on the plate
  air:
    density_kg_m3: 1.204
    viscosity_pa_s: 1.81e-5
  gravity_m_s2: 9.81        # along -z, towards the plate
  physics:
    drag: true
    jet: true               # false: still air
    gravity: true
    added_mass: true
    shot_collisions: true
    shot_restitution: 1.0   # shot-shot; 1 is elastic
  outputs:
    trajectories: 100       # record the paths of the first 100 shots (Fig. 3); default 0
    events: true            # per-impact and per-collision tables (Figs. 4-5); default false
