# The paper's perch (undisturbed): launch at 7 m/s towards a perch at x = 3.5 m.
# Units SI, angles in rad unless the key says _deg. Every key is optional; the
# values below are the defaults (DESIGN.md, README "Model and defaults").
name: perch
glider:            # MIT perching glider "R1" (Drake GliderPlant.m); chord·span = wing_area
  mass: 0.08
  inertia: 0.0015
  wing_area: 0.0885
  elevator_area: 0.0147
  wing_arm: 0.0
  tail_arm: 0.27
  elevator_arm: 0.022
  chord: 0.15
  air_density: 1.204
  gravity: 9.81
  elevator_min: -0.9473
  elevator_max: 0.4463
  elevator_rate_max: 13.0
model:
  wing: vpm                 # vpm | flat_plate (quasi-static baseline)
  bound_vortices: 20        # N_b
  core_radius_chords: 0.02  # r_c / c
  shed_offset: convective   # convective (a fraction of the flow's travel past the edge) | fixed (paper)
  shed_fraction: 0.25       # convective: that fraction (Katz & Plotkin: 0.2-0.3)
  shed_floor_chords: 0.005  # convective: least distance from the edge / c
  shed_offset_chords: 0.02  # fixed: δ_s / c
  lev_criterion: suction    # suction (LE suction over the steady plate's at α_crit) | alpha (paper)
  decay_rate: 0.2           # γ [1/s]
  alpha_crit_deg: 15.0      # LEV shedding onset of the steady plate
  max_wake_particles: 60    # N_w,max
  merge_rule: weighted      # weighted (|Γ| centroid) | mean (paper)
  ref_chord_fraction: 0.25  # wing reference point x_w from the LE
  max_disturbance_pairs: 2
  pair_kernel: fast         # fast (f32 CPU: rsqrt + Newton, 4.5e-7) | exact; f64 always exact
simulation:
  dt: 0.01
  steps: 77
  precision: f64
  initial_state: [0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0]   # x, z, θ, φ, ẋ, ż, θ̇
  elevator_rate_schedule: [[0.0, -4.0], [0.15, 0.0]]    # [t_start, φ̇]: pull up, then hold
planner:                    # MPPI, paper §IV-A
  horizon_steps: 77
  samples: 256
  iterations: 3             # per replan in flight
  offline_iterations: 40    # vpm plan
  temperature: 0.05         # λ
  noise_std: 3.0            # σ [rad/s] per step
  noise_smoothing_steps: 5  # moving-average window of the noise (1 = white)
  target_state: [3.5, 0.0, 0.7853981634, 0.0, 0.5, -0.5, 0.0]   # x_d
  terminal_weights: [10, 10, 1, 0, 0.2, 0.2, 0.2]                # Q
  seed: 0
policy:                     # least squares + TVLQR, paper §IV-B
  samples: 256              # K perturbed rollouts
  state_std: [0.01, 0.01, 0.01, 0.01, 0.1, 0.1, 0.1]   # Σ_x^½
  input_std: 1.0                                        # Σ_u^½ [rad/s]
  state_weights: [0.1, 0.1, 5.0, 0.1, 0.1, 0.1, 5.0]   # Q_c
  final_weights: [400, 400, 10, 1, 1, 1, 1]            # Q_f,c
  input_weight: 0.01                                    # R_c
