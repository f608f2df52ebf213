# The perch with the vortex ring of paper §V, fired head on along the perch's approach from
# a cannon 3.8 m beyond the perch, 0.15 s before launch: a real ring of the cannon's 0.28 m
# cutout translating at the measured 7.5 m/s, planarized as a pair with Kelvin's circulation
# for a core a = 0.15 R (Γ ≈ 3.5 m²/s) and its translation imposed (model.ring_pair);
# `ring_model: paper_pair` is the paper's planarization (Γ from the speed, ≈ 13 m²/s). The
# glider flies through the pair's axis whenever the operator fires, so a blind controller is
# hit in nearly every trial (README: why this setup). `vpm fly` flies it with the ring fired
# by a simulated operator; the condition says whether the controller uses the pressure
# trigger (compensated) or ignores it. `vpm fly --characterize` measures speed, Γ and the
# trigger offset.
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
  speed: 7.5                # m/s, measured between two pressure sensors 2 m apart
  separation: 0.28          # m, cannon cutout diameter
  core_radius: 0.021        # m, a = 0.15 R (rings from cannons: a/R ≈ 0.1-0.2)
  ring_model: kelvin_ring   # paper_pair (Γ from the speed) | kelvin_ring (a real ring's Γ, translation imposed)
  cut: fade                 # cut by the wing: fade over d/U | instant (paper)
  center: [7.27, -0.38]     # m, pair centre when fired; it meets the glider near x = 2.77 m, t = 0.45 s
  direction_deg: 180.0      # travel direction (back along the approach, head on)
  inject_time: -0.15        # s after launch: fired 0.15 s before the glider leaves (SITL adds jitter)
  sensor_position: [6.97, -0.38]  # the pressure sensor in the ring's path, 0.3 m from the cannon
  sensor_facing_deg: 0.0         # its outward normal (facing the oncoming ring)
  offset_from_sensor: [0.061, 0.0]  # pair centre at the +15 Pa trigger (vpm fly --characterize)
