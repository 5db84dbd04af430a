# A 6-cable suspended robot: our own design in the style of the NIST RoboCrane (an inverted
# Stewart platform hung from three pairs of winches): three base vertices 120 degrees apart on
# a 1.2 m radius, a triangular platform of 0.25 m radius whose three corners each carry two
# cables, one to each neighbouring base vertex (an octahedron). Plausible numbers, not a
# published robot's. With m = 6 the robot is fully determined: the tensions that hold a wrench
# are unique (no redundancy to steer them), the controller says so and still runs.
# SI units throughout (m, kg, s, N, rad). Base frame B: origin at the centre of the base
# triangle on the ceiling, z up; the platform hangs below (z < 0).

robot:
  name: six-cable (RoboCrane-style octahedron)
  # one anchor per cable, the two of a base vertex 0.12 m apart
  base_anchors:
    - [1.0692, -0.548, 0.0]
    - [0.06, 1.2, 0.0]
    - [-0.06, 1.2, 0.0]
    - [-1.0692, -0.548, 0.0]
    - [-1.0092, -0.652, 0.0]
    - [1.0092, -0.652, 0.0]
  # one point per cable; cables (1, 2), (3, 4), (5, 6) share a platform corner
  platform_points:
    - [0.2165, 0.125, 0.05]
    - [0.2165, 0.125, 0.05]
    - [-0.2165, 0.125, 0.05]
    - [-0.2165, 0.125, 0.05]
    - [0.0, -0.25, 0.05]
    - [0.0, -0.25, 0.05]
  mass: 12.0
  # a 0.45 x 0.45 x 0.1 m plate of 12 kg about its centroid (kg m^2)
  inertia:
    - [0.2125, 0.0, 0.0]
    - [0.0, 0.2125, 0.0]
    - [0.0, 0.0, 0.405]
  center_of_mass: [0.0, 0.0, 0.0]
  gravity: [0.0, 0.0, -9.81]
  home_pose: [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]

cables:
  # hanging at home each cable carries 29.8 N
  tension_min: 5.0
  tension_max: 300.0

workspace:
  # every pose of this box holds the platform's weight within [10, 295] N (tests/test_example_robots.py)
  position_min: [-0.2, -0.2, -1.25]
  position_max: [0.2, 0.2, -0.75]
  angle_max: [0.1, 0.1, 0.1]

winch:
  drum_radius: 0.03
  friction_feedforward: true
  rotor_inertia: 1.0e-3
  viscous_friction: 5.0e-3
  coulomb_friction: 0.1
  friction_velocity_band: 0.05
  cable_stiffness: 2.0e+5

encoder:
  metres_per_count: 1.0e-5
  length_at_zero: 0.0

emulator:
  physics_rate_hz: 2000
  cable:
    stiffness: 2.0e+5
    damping: 50.0
  winch:
    rotor_inertia: 1.0e-3
    viscous_friction: 5.0e-3
    coulomb_friction: 0.1
    friction_velocity_band: 0.05
    torque_limit: 10.0        # 300 N x 0.03 m = 9 N m
  drive:
    torque_time_constant: 1.5e-3
    holding_brake: true
    brake_torque: 10.0
  tension_sensor:
    noise_std: 0.2
    offset: 0.0
    cutoff_hz: 200.0
    full_scale: 500.0
  # floor: absent, so it lies below the workspace by the platform's reach (sim/geometry.py)

canopen:
  sync_period_us: 5000
  sync_counter_overflow: 240
  heartbeat_producer_ms: 200
  heartbeat_consumer_ms: 500
  devices:
    drive:
      eds: drive_cia402.eds
      device_type: 0x00020192
      vendor_id: 0x00000CD7
      product_code: 0x00000402
      nodes: [0x01, 0x02, 0x03, 0x04, 0x05, 0x06]
      mode: 10
      pdos:
        rpdo1: {map: [0x6040, 0x6071], transmission: 1}
        tpdo1: {map: [0x6041, 0x6077], transmission: 255, inhibit_ms: 10, event_ms: 100}
    encoder:
      eds: encoder_cia406.eds
      device_type: 0x00020196
      vendor_id: 0x00000CD7
      product_code: 0x00000406
      nodes: [0x11, 0x12, 0x13, 0x14, 0x15, 0x16]
      pdos:
        tpdo1: {map: [0x6004], transmission: 1}
    tension:
      eds: tension_cia404.eds
      device_type: 0x00020194
      vendor_id: 0x00000CD7
      product_code: 0x00000404
      nodes: [0x21, 0x22, 0x23, 0x24, 0x25, 0x26]
      pdos:
        tpdo1: {map: ["0x9130:1"], transmission: 1}
