# A 12-cable fully constrained robot: our own design in the style of the redundant parallel
# cable robots of the literature (IPAnema-like): a 3 x 3 x 2.5 m frame, eight cables from the
# post tops (two per post, crossed onto the platform's opposite corners) and four from the post
# feet pulling down, so the platform is held from above and below. Plausible numbers, not a
# published robot's: a 0.4 x 0.4 x 0.3 m platform of 20 kg, tensions 20-600 N.
# SI units throughout (m, kg, s, N, rad). Base frame B: origin on the floor at the centre of the
# frame, z up. Platform frame P: origin at the platform's centre.

robot:
  name: twelve-cable (fully constrained, 3 x 3 x 2.5 m)
  base_anchors:
    - [1.5, 1.38, 2.5]
    - [1.38, 1.5, 2.5]
    - [-1.5, 1.38, 2.5]
    - [-1.38, 1.5, 2.5]
    - [-1.5, -1.38, 2.5]
    - [-1.38, -1.5, 2.5]
    - [1.5, -1.38, 2.5]
    - [1.38, -1.5, 2.5]
    - [1.5, 1.5, 0.1]
    - [-1.5, 1.5, 0.1]
    - [-1.5, -1.5, 0.1]
    - [1.5, -1.5, 0.1]
  platform_points:
    - [-0.2, 0.2, 0.15]
    - [0.2, -0.2, 0.1]
    - [0.2, 0.2, 0.15]
    - [-0.2, -0.2, 0.1]
    - [0.2, -0.2, 0.15]
    - [-0.2, 0.2, 0.1]
    - [-0.2, -0.2, 0.15]
    - [0.2, 0.2, 0.1]
    - [0.2, 0.2, -0.15]
    - [-0.2, 0.2, -0.15]
    - [-0.2, -0.2, -0.15]
    - [0.2, -0.2, -0.15]
  mass: 20.0
  # a 0.4 x 0.4 x 0.3 m box of 20 kg about its centroid (kg m^2)
  inertia:
    - [0.41667, 0.0, 0.0]
    - [0.0, 0.41667, 0.0]
    - [0.0, 0.0, 0.53333]
  # the tool hangs under the centre: 3 cm below O_P
  center_of_mass: [0.0, 0.0, -0.03]
  gravity: [0.0, 0.0, -9.81]
  home_pose: [0.0, 0.0, 1.2, 0.0, 0.0, 0.0]

cables:
  tension_min: 20.0
  tension_max: 600.0

workspace:
  # every pose of this box holds the platform's weight within [40, 580] N (tests/test_example_robots.py)
  position_min: [-0.5, -0.5, 0.8]
  position_max: [0.5, 0.5, 1.6]
  angle_max: [0.2, 0.2, 0.2]

winch:
  drum_radius: 0.04
  friction_feedforward: true
  rotor_inertia: 2.0e-3
  viscous_friction: 1.0e-2
  coulomb_friction: 0.15
  friction_velocity_band: 0.05
  cable_stiffness: 3.0e+5
  # the start-up's command is the middle of 20-600 N, the platform hangs at 20-60 N: with the
  # 20 N default the stretch estimate follows the command (0.97 mm off) and start-up FK fails
  stretch_max_deviation: 300.0

encoder:
  metres_per_count: 1.0e-5
  length_at_zero: 0.0

emulator:
  physics_rate_hz: 2000
  cable:
    stiffness: 3.0e+5
    damping: 80.0
  winch:
    rotor_inertia: 2.0e-3
    viscous_friction: 1.0e-2
    coulomb_friction: 0.15
    friction_velocity_band: 0.05
    torque_limit: 30.0        # 600 N x 0.04 m = 24 N m
  drive:
    torque_time_constant: 1.5e-3
    holding_brake: true
    brake_torque: 30.0
  tension_sensor:
    noise_std: 0.3
    offset: 0.0
    cutoff_hz: 200.0
    full_scale: 1000.0
  floor:
    height: 0.0

loop:
  # 12 winches: SYNC + 12 drive commands + 12 encoders + 12 tensions are ~3500 bit a cycle,
  # over 60 % of a 1 Mbit/s bus at 200 Hz; at 100 Hz it is ~35 %
  rate_hz: 100.0

canopen:
  sync_period_us: 10000
  sync_counter_overflow: 240
  heartbeat_producer_ms: 200
  heartbeat_consumer_ms: 500
  devices:
    drive:
      eds: drive_cia402.eds
      device_type: 0x00020192
      vendor_id: 0x00000CD7
      product_code: 0x00000402
      nodes: [0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B, 0x0C]
      mode: 10
      pdos:
        rpdo1: {map: [0x6040, 0x6071], transmission: 1}
        tpdo1: {map: [0x6041, 0x6077], transmission: 255, inhibit_ms: 10, event_ms: 100}
    encoder:
      eds: encoder_cia406.eds
      device_type: 0x00020196
      vendor_id: 0x00000CD7
      product_code: 0x00000406
      nodes: [0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18, 0x19, 0x1A, 0x1B, 0x1C]
      pdos:
        tpdo1: {map: [0x6004], transmission: 1}
    tension:
      eds: tension_cia404.eds
      device_type: 0x00020194
      vendor_id: 0x00000CD7
      product_code: 0x00000404
      nodes: [0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2A, 0x2B, 0x2C]
      pdos:
        tpdo1: {map: ["0x9130:1"], transmission: 1}
