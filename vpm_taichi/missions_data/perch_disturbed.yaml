# The perch with the vortex ring of paper §V: a counter-rotating pair (±Γ) that
# self-propels at the measured 7.5 m/s with the cannon's 0.28 m cutout as separation.
# `vpm fly` flies it with the ring fired by a simulated operator; the condition says
# whether the controller uses the pressure trigger (compensated) or ignores it.
name: perch_disturbed
condition: compensated      # undisturbed | uncompensated | compensated
backend: sim                # sim | hardware
simulation:
  dt: 0.01
  steps: 77
  precision: f64
  initial_state: [0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0]
  elevator_rate_schedule: [[0.0, -4.0], [0.15, 0.0]]
disturbance:
  speed: 7.5                # m/s, measured between two pressure sensors
  separation: 0.28          # m, cannon cutout diameter
  ring_model: paper_pair    # paper_pair (Γ from the speed) | kelvin_ring (a real ring's Γ, translation imposed)
  cut: fade                 # cut by the wing: fade over d/U | instant (paper) | none
  center: [2.5, -2.5]       # m, pair centre when fired (cannon 2.5 m below the path)
  direction_deg: 90.0       # travel direction (up)
  inject_time: 0.05         # s after launch (the operator's nominal; SITL adds jitter)
  sensor_position: [2.5, -2.0]   # the pressure sensor, in the ring's path
  sensor_facing_deg: -90.0       # its outward normal (facing the oncoming ring)
  offset_from_sensor: [0.0, -0.225]  # pair centre at the +15 Pa trigger (vpm fly --characterize)
