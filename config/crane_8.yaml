# An 8-cable suspended crane at building scale: our own design in the style of the large
# suspended robots in the literature (CoGiRo-like: four posts carrying two winches each, the
# cables crossed so that each post's pair pulls on opposite corners of the platform). The
# numbers are plausible, not a published robot's: a 12 x 9 x 5 m frame, a 100 kg platform whose
# centre of mass sits 26 cm above the platform frame, a full inertia tensor with products,
# tensions 100-4000 N, drives of 300 N m at the drum shaft, 5 kN load cells.
# SI units throughout (m, kg, s, N, rad). Base frame B: origin on the floor at the centre of the
# frame, z up. Platform frame P: origin at the centre of the platform's bottom face.

robot:
  name: crane-8 (12 x 9 x 5 m suspended crane)
  # one anchor per cable at the post tops (z = 5 m), 0.35 m apart along the frame's sides
  base_anchors:
    - [6.0, 4.15, 5.0]
    - [5.65, 4.5, 5.0]
    - [-6.0, 4.15, 5.0]
    - [-5.65, 4.5, 5.0]
    - [-6.0, -4.15, 5.0]
    - [-5.65, -4.5, 5.0]
    - [6.0, -4.15, 5.0]
    - [5.65, -4.5, 5.0]
  # one attachment point per cable on a 1.0 x 0.8 x 0.6 m platform (x, y, z): the first cable
  # of each post at a top corner, the second 15 cm lower on the diagonally opposite corner
  platform_points:
    - [-0.5, 0.4, 0.6]
    - [0.5, -0.4, 0.45]
    - [0.5, 0.4, 0.6]
    - [-0.5, -0.4, 0.45]
    - [0.5, -0.4, 0.6]
    - [-0.5, 0.4, 0.45]
    - [-0.5, -0.4, 0.6]
    - [0.5, 0.4, 0.45]
  mass: 100.0
  # about the centre of mass, frame P (kg m^2): a 1.0 x 0.8 x 0.6 m box of 100 kg plus the
  # products of an off-centre tool
  inertia:
    - [8.3333, -0.8, 1.1]
    - [-0.8, 11.3333, -0.5]
    - [1.1, -0.5, 13.6667]
  center_of_mass: [0.0, 0.0, 0.26]
  gravity: [0.0, 0.0, -9.81]
  home_pose: [0.0, 0.0, 2.0, 0.0, 0.0, 0.0]

cables:
  # 8 mm steel wire rope: the floor keeps every cable taut; 4 kN leaves the 5 kN cells margin.
  # Hanging at home each cable carries 360-400 N.
  tension_min: 100.0
  tension_max: 4000.0

workspace:
  # every pose of this box holds the platform's weight within [150, 3950] N (checked on load of
  # a trajectory, and by tests/test_example_robots.py)
  position_min: [-2.5, -2.0, 1.0]
  position_max: [2.5, 2.0, 3.0]
  angle_max: [0.2, 0.2, 0.2]

winch:
  drum_radius: 0.06           # 4000 N x 0.06 m = 240 N m at the drum shaft
  friction_feedforward: true
  rotor_inertia: 0.01
  viscous_friction: 0.5
  coulomb_friction: 1.0
  friction_velocity_band: 0.05
  cable_stiffness: 5.0e+5     # EA ~ 4 MN over ~7.5 m
  # a tension reading may pull the stretch compensation up to 300 N from the command (a failed
  # cell moves a length by at most 300 / 5e5 = 0.6 mm): the drums' inertia and friction make
  # readings tens of newtons off the command at this scale, the paper's 20 N would make FK follow
  # the command instead of the cable (controller/stretch.py)
  stretch_max_deviation: 300.0

encoder:
  metres_per_count: 2.0e-5    # 20 um of cable per count
  length_at_zero: 0.0

emulator:
  physics_rate_hz: 2000
  cable:
    stiffness: 5.0e+5
    damping: 900.0            # ~6 % of critical on the cable-winch modes
  winch:
    # direct-drive torque motors: reflected cable-side mass J / r^2 ~ 2.8 kg. A geared winch
    # of 0.02 kg m^2 and more (5.6 kg) puts the cable-drum resonance (~300 rad/s) where the
    # 200 Hz loop with the default gains turns it into an instability: slower gains or a
    # faster loop are needed there.
    rotor_inertia: 0.01
    viscous_friction: 0.5
    coulomb_friction: 1.0     # 17 N of cable tension
    friction_velocity_band: 0.05
    torque_limit: 300.0       # a 300 N m drive at the drum shaft
  drive:
    torque_time_constant: 2.0e-3
    holding_brake: true
    brake_torque: 300.0
  tension_sensor:
    noise_std: 2.0
    offset: 0.0
    cutoff_hz: 200.0
    full_scale: 5000.0        # 5 kN load cells
  floor:
    height: 0.0               # the frame's origin is on the floor
    stiffness: 2.0e+5
    damping: 3000.0

control:
  # a slower reaching law than the default's q = 20 (1/s): the platform's y-rx sway mode is
  # the least damped one of this geometry
  gains: {q: 10.0}

safety:
  # kN tensions: the commanded tension may move 100 N a cycle (20 kN/s at 200 Hz)
  tension_rate_limit_n_per_cycle: 100.0

canopen:
  sync_period_us: 5000
  sync_counter_overflow: 240
  heartbeat_producer_ms: 200
  heartbeat_consumer_ms: 500
  devices:
    drive:
      eds: drive_cia402_crane.eds   # the crane's drives: 100 N·m rated (0x6076)
      rated_torque_nm: 100.0    # checked at commissioning; ±3276.7 N·m in 0.1 N·m steps
      device_type: 0x00020192
      vendor_id: 0x00000CD7
      product_code: 0x00000402
      nodes: [0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08]
      mode: 10
      pdos:
        rpdo1: {map: [0x6040, 0x6071], transmission: 1}
        tpdo1: {map: [0x6041, 0x6077], transmission: 255, inhibit_ms: 10, event_ms: 100}
    encoder:
      eds: encoder_cia406.eds
      device_type: 0x00020196
      vendor_id: 0x00000CD7
      product_code: 0x00000406
      nodes: [0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18]
      pdos:
        tpdo1: {map: [0x6004], transmission: 1}
    tension:
      eds: tension_cia404.eds
      device_type: 0x00020194
      vendor_id: 0x00000CD7
      product_code: 0x00000404
      nodes: [0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28]
      full_scale_n: 5000.0      # 5 kN load cells; 0.01 N a count (0x6132 = 2): 0.0002 %
      pdos:
        tpdo1: {map: ["0x9130:1"], transmission: 1}
