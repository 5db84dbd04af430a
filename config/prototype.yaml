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
  # Table 2: platform attachment corners p_1..p_4 in frame P (m).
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
  # 0..50 N; a positive floor keeps every cable taut.
  tension_min: 5.0
  tension_max: 120.0

workspace:
  # Box the pose must stay in (m, rad); trajectories are checked against it before start.
  position_min: [-0.30, -0.30, -1.35]
  position_max: [0.30, 0.30, -0.65]
  angle_max: [0.45, 0.45, 0.45]

winch:
  # Drum radius (m): torque = tension x radius.
  drum_radius: 0.03

encoder:
  # Absolute multi-turn encoder per winch: cable length = length_at_zero + metres_per_count * counts.
  # 0.1 mm of cable per count.
  metres_per_count: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]
  length_at_zero: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
