# The perch with the vortex ring of paper §V: a counter-rotating pair (±Γ) that
# self-propels at the measured 7.5 m/s with the cannon's 0.28 m cutout as separation.
name: perch_disturbed
simulation:
  dt: 0.01
  steps: 77
  precision: f64
  initial_state: [0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0]
  elevator_rate_schedule: [[0.0, -4.0], [0.15, 0.0]]
disturbance:
  speed: 7.5            # m/s, measured between two pressure sensors
  separation: 0.28      # m, cannon cutout diameter
  center: [2.5, -1.0]   # m, pair centre when injected
  direction_deg: 90.0   # travel direction (up)
  inject_time: 0.3      # s
