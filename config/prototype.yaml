# The heave-compensation crane prototype of Lv, Tao, Ji (2017), "Sliding Mode Control of
# Cable-Driven Redundancy Parallel Robot with 6 DOF Based on Cable-Length Sensor Feedback".
# SI units throughout (m, kg, s, N, rad). Base frame B: origin at the centre of the base
# platform, z up; the end-effector hangs below it (z < 0).

robot:
  name: lv-tao-ji-2017 prototype
  # Table 2: base anchors B_1..B_8 in frame B (m).
  base_anchors:
    - [0.888, 0.053, 0.0]
    - [0.053, 0.888, 0.0]
    - [-0.053, 0.888, 0.0]
    - [-0.888, 0.053, 0.0]
    - [-0.888, -0.053, 0.0]
    - [-0.053, -0.888, 0.0]
    - [0.053, -0.888, 0.0]
    - [0.888, -0.053, 0.0]
  # Table 2: platform attachment corners p_1..p_4 in frame P (m): the paper's form, corners
  # plus cable_corners; another robot may list one point per cable (docs/conventions.md).
  platform_points:
    - [0.090, 0.240, 0.098]
    - [-0.090, 0.240, 0.098]
    - [-0.090, -0.240, 0.098]
    - [0.090, -0.240, 0.098]
  # Corner (1..4) of each cable 1..8: corner j carries cables (2j-1, 2j) (eq. 2).
  cable_corners: [1, 1, 2, 2, 3, 3, 4, 4]
  # Table 1 (m): base length/width and platform length/width. Informational; checked
  # against the anchors on load (within 5 mm) so a typo in either is caught.
  dimensions:
    l_B1: 1.776
    l_B2: 1.776
    w_B1: 0.105
    w_B2: 0.105
    w_P: 0.180
    l_P: 0.480
  # Section 5: end-effector mass (kg).
  mass: 16.576
  # The paper gives no inertia. Assumed: a uniform box of w_P x l_P x h = 0.180 x 0.480 x
  # 0.098 m (x, y, z), mass 16.576 kg, about its centroid:
  #   Ixx = m (l_P^2 + h^2)/12, Iyy = m (w_P^2 + h^2)/12, Izz = m (w_P^2 + l_P^2)/12.
  inertia:
    - [0.33152, 0.0, 0.0]
    - [0.0, 0.05802, 0.0]
    - [0.0, 0.0, 0.36300]
  # Centre of mass in frame P (m). The paper's dynamics (eqs. 23-25) take O_P as the
  # centroid; this is that assumption, written down.
  center_of_mass: [0.0, 0.0, 0.0]
  gravity: [0.0, 0.0, -9.81]
  # Section 5: initial pose [x, y, z, rx, ry, rz] (m, rad).
  home_pose: [0.0, 0.0, -1.19, 0.0, 0.0, 0.0]

cables:
  # Tension limits (N), the same for every cable. The paper's tension plots stay within
  # 0..50 N. The floor keeps every cable taut: 10 N is three times the winch's Coulomb
  # friction seen at the cable (0.1 N m / 0.03 m = 3.3 N); at 5 N a reeling-in winch under the
  # wave disturbance let cables go slack.
  tension_min: 10.0
  tension_max: 120.0

workspace:
  # Box the pose must stay in (m, rad); trajectories are checked against it before start.
  position_min: [-0.30, -0.30, -1.35]
  position_max: [0.30, 0.30, -0.65]
  angle_max: [0.45, 0.45, 0.45]

winch:
  # Drum radius (m): torque = tension x radius.
  drum_radius: 0.03
  # The controller's model of the winch for a drive-torque feed-forward of friction and rotor
  # inertia along the reference (controller/winch.py): identify these on the rig. The values
  # here are the emulator's (emulator.winch). Units: kg m^2, N m s/rad, N m, rad/s.
  friction_feedforward: true
  rotor_inertia: 1.0e-3
  viscous_friction: 5.0e-3
  coulomb_friction: 0.1
  friction_velocity_band: 0.05
  # Axial stiffness of each cable (N/m, one value or one per cable) for the stretch compensation
  # (controller/stretch.py): FK and the cable monitor use L_drum + T/k, T the measured tension
  # (the command where the sensor's frame is stale). 0 or absent: off. Identify on the rig
  # (tension against drum length with the platform held); the value here is the emulator's
  # (emulator.cable.stiffness). Without it the commanded tension feeds into the measured
  # pose and the loop is stable only thanks to the winches' friction (docs/control.md).
  cable_stiffness: 2.0e+5

encoder:
  # Absolute multi-turn encoder per winch: cable length = length_at_zero + metres_per_count * counts.
  # 0.1 mm of cable per count.
  metres_per_count: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]
  length_at_zero: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

can:
  # The bus (drivers/config.py). interface and channel are left unset so python-can's own
  # config decides (CAN_INTERFACE / CAN_CHANNEL, ~/.canrc); with none of them: the in-process
  # virtual bus, channel "cdrpr". On a rig e.g. interface: socketcan, channel: can0.
  # CLI flags --interface/--channel/--bitrate override this section.
  bitrate: 1000000          # nominal bit rate (bit/s); the budget (cdrpr can-map) uses it
  fd: false                 # CAN FD; with fd: true set data_bitrate for the data phase
  load_limit: 0.6           # a loop rate above this bus load is refused
  receive_own_messages: false
  # dbc: cdrpr.dbc          # frame map (default: the shipped config/cdrpr.dbc)

emulator:
  # The emulated prototype (sim/): physics of the plant on the other side of the bus. Nothing
  # here is read by the controller. Every key is optional; the values below are the defaults.
  # Physics rate (Hz): fixed-step RK4; must be an integer multiple of loop.rate_hz.
  physics_rate_hz: 2000
  # Start pose [x, y, z, rx, ry, rz] (m, rad); null: robot.home_pose. The plant starts at rest
  # there in static equilibrium (a distribution of the gravity wrench within the tension limits).
  initial_pose: null
  cable:
    # Axial spring constant per cable (N/m), taken constant over the workspace: steel wire rope
    # of ~2 mm (EA ~ 3e5 N) at ~1.5 m length. Slack cables pull nothing (unilateral).
    # RK4 at 2 kHz: the cable-winch modes sit at 440-580 rad/s (|lambda h| <= 0.3 against RK4's
    # stability limit of ~2.8, so k could grow ~80x); the start-up check refuses unstable values.
    stiffness: 2.0e+5
    # Axial damping (N s/m): 5-8 % of critical on the cable-winch modes.
    damping: 50.0
  winch:
    # Inertia at the drum shaft (kg m^2): geared servo rotor reflected through the gearbox plus
    # the drum. Assumed; the paper gives none. Reflected cable-side mass J / r^2 ~ 1.1 kg.
    rotor_inertia: 1.0e-3
    # Viscous friction (N m s/rad) and Coulomb friction (N m) at the drum shaft: 0.1 N m is
    # ~3.3 N of cable tension at r = 0.03 m (the paper blames friction for its largest errors).
    viscous_friction: 5.0e-3
    coulomb_friction: 0.1
    # The Coulomb sign is smoothed as tanh(speed / band) (rad/s; 0.05 rad/s = 1.5 mm/s of cable).
    # Its slope makes the fastest mode of the plant, coulomb_friction / band / rotor_inertia =
    # 2000 1/s (|lambda h| = 1.0 at 2 kHz, RK4's limit ~2.8); a narrower band is refused.
    friction_velocity_band: 0.05
    # Motor torque limit at the drum shaft (N m): 5 N m holds ~167 N of tension.
    torque_limit: 5.0
  drive:
    # First-order torque loop of the servo drive (s).
    torque_time_constant: 1.5e-3
    # A disabled drive's power stage is off (zero torque). With a holding brake it clamps its
    # winch instead (stick-slip: holds up to brake_torque N m, slips against it beyond). A
    # crane's winches have one: the platform rests on the brakes until the drives are enabled,
    # and a safe stop leaves it hanging where it stopped.
    holding_brake: true
    brake_torque: 5.0
  encoder:
    # Extra jitter of the absolute encoders (+- counts, uniform); 0: exact quantisation at
    # encoder.metres_per_count.
    noise_counts: 0
  tension_sensor:
    # Load cells: white noise (N, standard deviation), constant offset (N, one value or one per cable),
    # first-order low-pass cut-off (Hz; 0: none), range [0, full_scale] N.
    noise_std: 0.2
    offset: 0.0
    cutoff_hz: 200.0
    full_scale: 500.0
  disturbance:
    # Wave-induced force (axis x, y, z: N) and moment (rx, ry, rz: N m) on the end-effector,
    # frame B, at the centre of mass: a sum of A sin(2 pi t / period + phase). Off by default.
    enabled: false
    components:
      - {axis: z, amplitude: 8.0, period: 6.0, phase: 0.0}
      - {axis: x, amplitude: 3.0, period: 9.0, phase: 1.0}
      - {axis: rx, amplitude: 0.5, period: 7.0, phase: 0.5}
  mismatch:
    # The true plant against the controller's model: mass = robot.mass x mass_scale,
    # inertia = robot.inertia x inertia_scale.
    mass_scale: 1.0
    inertia_scale: 1.0
  payload:
    # Extra mass (kg) picked up at `time` (s; null: never) at `offset` (frame P, m; null: the
    # centre of mass). The composite centre of mass and inertia follow (parallel axes).
    mass: 0.0
    time: null
    offset: null
  floor:
    # The floor under the robot (assumed; the paper gives no frame height): penalty contact at
    # the platform's contact points (null: the four corners at z_P = 0), so a dropped platform
    # lands and its cables go slack. Stiffness (N/m) and damping (N s/m) per contact point,
    # Coulomb friction coefficient.
    enabled: true
    height: -1.6
    stiffness: 2.0e+4
    damping: 300.0
    friction: 0.5
    contact_points: null
  # The emulator runner's keys (sim/run_config.py, docs/emulator.md; read by the whole-file
  # loader, defaults shown):
  # - command_timeout_cycles: 10  a drive enabled without a DRIVE_CMD for more than this many
  #   control periods faults (CiA 402 error 0x8250, EMCY)
  # - seed: 0  the sensor noise (numpy PCG64): the same seed, the same readings
  # - faults: []  scheduled faults, e.g. [{kind: tension-dead, device: 3, at: 2.5},
  #   "bus-silence@4+0.1"]; kinds: drop, delay, corrupt, stuck-encoder, encoder-jump,
  #   tension-dead, tension-bias, drive-fault, cable-break, bus-silence (CLI: --fault)

loop:
  # Control rate (Hz): one SYNC per cycle. The bus budget refuses a rate the bus cannot carry.
  rate_hz: 200.0
  # Wall clock: wait for this cycle's sensor frames up to this fraction of a period after SYNC.
  receive_fraction: 0.8
  # Lockstep: give up waiting for sensor frames after this long (s).
  lockstep_timeout_s: 2.0
  # Freeze and disable the garbage collector while the loop runs (no collection pauses).
  gc_freeze: true
  # Tracking statistics in the report start this long after tracking begins (s).
  settling_s: 1.0
  # Wall clock: SCHED_FIFO priority of the loop thread (and of the emulator and the loopback
  # bridge when they run as processes); 0 keeps normal scheduling. Needs root or CAP_SYS_NICE,
  # else the run warns once and goes on with normal scheduling.
  realtime_priority: 20

safety:
  stale_cycles: 3               # a sensor frame missing or stale this many cycles in a row
  fk_failures: 2                # FK failures in a row
  fk_residual_jump_m: 0.005     # a jump of the FK length residual between two cycles (m)
  infeasible_cycles: 10         # infeasible tension distributions in a row
  overruns_in_a_row: 5          # cycles in a row whose own work took longer than a period
  # wall clock: a wake-up this late (a host stall) skips to the current cycle and rides through
  # (the drives hold the last command; the emulated drives time out after 10 cycles, 50 ms);
  # later than this: overrun trip (s)
  max_stall_s: 0.04
  heartbeat_timeout_s: 1.0      # start-up: every node's heartbeat within this (s)
  # running: a node whose last heartbeat is older than this is lost (the heartbeat consumer of
  # CiA 301 on the cycle clock; 2.5 x the nodes' 200 ms producer time) (s)
  node_lost_s: 0.5
  enable_timeout_s: 1.0         # start-up: every drive in operation enabled within this (s)
  ramp_s: 0.5                   # start-up tension ramp (s)
  stop_ramp_s: 0.5              # controlled stop: ramp to the static tensions, then disable (s)
  hold_s: 0.5                   # safe hold after a fault, before the controlled stop (s)
  max_position_error_m: 0.05    # tracking: |X_d - X| position limit (m)
  max_angle_error_rad: 0.1      # tracking: per-axis angle error limit (rad)
  max_speed_m_s: 1.0            # estimated speed limit (m/s)
  max_angular_rate_rad_s: 3.0   # estimated Euler-rate limit (rad/s)
  tension_rate_limit_n_per_cycle: 10.0  # largest change of a commanded tension per cycle (N)

control:
  # Sliding-mode gains (controller/smc.py, eqs. 26-35). A preset by name: "default" (tuned,
  # docs/control.md), the paper's section-5 experiments "paper-heave-step", "paper-sway",
  # "paper-surge", "paper-heave", "paper-pitch", "paper-roll", "paper-yaw" (K = 2, delta = 5,
  # Ce and Q as printed), or "paper" = the paper's preset of the trajectory being run.
  preset: default
  # Overrides of the preset above, per axis [x, y, z, rx, ry, rz] or one value for all:
  #   c_e (Ce, 1/s): sliding surface S = de/dt + Ce e
  #   k (K, m/s^2 | rad/s^2), q (Q, 1/s): reaching law dS/dt = -K sat(S/delta) - Q S
  #   delta (m/s | rad/s): boundary layer of sat (eq. 35)
  #   d_lower, d_upper (N | N m): disturbance bounds D_L <= D <= D_U (eqs. 32-34)
  #   estimator_gain (1/s): rate of the integral disturbance estimate (~1/time constant)
  gains: {}
  # Own presets: name: {base: <built-in preset>, <any gain above>: ...}
  presets: {}
  # Online disturbance estimate (rejects an unknown payload); false reproduces the paper.
  disturbance_estimate: true
  distribution:
    # auto: the unconstrained optimum when it is inside the bounds, else the fallback QP;
    # also osqp, daqp-direct, closed-form (Pott); qpsolvers' are `cdrpr bench tension` only.
    method: auto
    fallback: daqp-direct        # osqp | daqp-direct (see `cdrpr bench tension`)
    reference: mid               # mid: (u_min + u_max)/2 | previous: last cycle's tensions
    rate_limit_n: null           # max change of a tension per cycle (N); null: none here
                                 # (the loop applies safety.tension_rate_limit_n_per_cycle)
    wrench_weight: 1.0e+4        # rho in rho |A^T u - w|^2 + |u - u_ref|^2
    eps: 1.0e-7                  # OSQP eps_abs = eps_rel

canopen:
  # The CANopen network (drivers/canopen_config.py, docs/can.md "CANopen"): what `cdrpr
  # commission` checks and writes, and what the emulated nodes serve. A vendor's EDS replaces
  # a shipped one (path relative to this file, else a shipped name); then set its device type
  # and identity here. Node ids: winch i is position i of each list.
  sync_period_us: 5000           # 0x1006 on every node: the loop period (200 Hz)
  sync_counter_overflow: 240     # 0x1019: SYNC carries a counter 1..240 (1 byte; 0 = none)
  heartbeat_producer_ms: 200     # 0x1017 of every node
  heartbeat_consumer_ms: 500     # a node silent this long is missing (drivers/heartbeat.py)
  boot_timeout_s: 2.0            # commissioning: every node's boot-up after NMT reset
  sdo_timeout_s: 0.3             # one SDO answer
  emulator_autostart: true       # emulated nodes go OPERATIONAL by themselves after boot-up
  controller_node_id: 0x7F       # the controller's heartbeat 0x77F, the nodes' 0x1016 consumer
  devices:
    drive:
      eds: drive_cia402.eds
      device_type: 0x00020192    # CiA 402, servo drive
      vendor_id: 0x00000CD7      # the emulated devices' (fictional) vendor
      product_code: 0x00000402
      nodes: [0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08]
      mode: 10                   # 0x6060: cyclic synchronous torque
      pdos:
        # controlword + target torque (‰ of 0x6076), every SYNC: 4 bytes
        rpdo1: {map: [0x6040, 0x6071], transmission: 1}
        # statusword + torque actual on change (at most every 10 ms) and every 100 ms:
        # not per cycle, which keeps the bus under 60 % at 200 Hz (docs/can.md)
        tpdo1: {map: [0x6041, 0x6077], transmission: 255, inhibit_ms: 10, event_ms: 100}
    encoder:
      eds: encoder_cia406.eds
      device_type: 0x00020196    # CiA 406, multi-turn absolute rotary encoder
      vendor_id: 0x00000CD7
      product_code: 0x00000406
      nodes: [0x11, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18]
      range: [0.0, 20.0]         # m of cable: a position outside is rejected (not a reading)
      pdos:
        tpdo1: {map: [0x6004], transmission: 1}            # position value U32, every SYNC
    tension:
      eds: tension_cia404.eds
      device_type: 0x00020194    # CiA 404, analog input
      vendor_id: 0x00000CD7
      product_code: 0x00000404
      nodes: [0x21, 0x22, 0x23, 0x24, 0x25, 0x26, 0x27, 0x28]
      range: [-50.0, 500.0]      # N: a process value outside is rejected (not a reading)
      full_scale_n: 500.0        # N: the load cells' capacity (cables.tension_max must fit)
      pdos:
        tpdo1: {map: ["0x9130:1"], transmission: 1}        # AI process value I32, every SYNC
