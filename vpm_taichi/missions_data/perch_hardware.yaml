# The perch on the real rig: motion capture in, the Arduino relay out (PPM to the
# transmitter's trainer port), the pressure sensor on the relay's A0. Copy and edit.
name: perch_hardware
backend: hardware
condition: compensated
hardware:
  mocap:
    system: vicon                 # vicon | optitrack | qualisys | vrpn
    host: 192.168.1.10
    rigid_body: glider
    forward_axis: "+x"            # mocap axis along the flight direction
    up_axis: "+z"
    body_forward_axis: "+x"       # body axis along the nose
    connect_timeout_s: 3.0
  relay:
    port: /dev/ttyUSB0
    baud: 115200
    channels: 8
    elevator_channel: 2           # Futaba
    neutral_us: 1500
    us_per_rad: 527.8             # measure: µs per rad of elevator deflection
    reverse: false
    min_us: 1000
    max_us: 2000
controller:
  rate_hz: 120
  replan_hz: 10
  planning_latency_s: 0.1
  replan_samples: 64              # fit the 100 ms deadline on a 2-core laptop
  replan_fit_samples: 64
  replan_iterations: 2
  launch_speed: 3.0
  safety_box: [-1.0, 6.0, -2.0, 2.0]
  stale_mocap_s: 0.05
  link_latency_s: 0.03
  mocap_latency_s: 0.008
  trigger_threshold_pa: 15.0
disturbance:
  speed: 7.5
  separation: 0.28
  direction_deg: 90.0
  sensor_position: [2.5, -2.0]    # where the sensor is, in the mocap frame
  sensor_facing_deg: -90.0
  offset_from_sensor: [0.0, -0.215]   # from the offline characterization
