"""The plant's compiled physics: the right-hand side (eqs. 2, 23, 24, winches, drives, floor)
and whole runs of RK4 steps with the holding brakes and the tension sensors' filter, in numba.

Everything here is a pure function of arrays; `sim.plant.Plant` owns them (state, drive inputs,
constants) and packs the constants with `pack_params` whenever they change (start, cable break,
payload). The arithmetic follows the scalar model of `sim/plant.py`'s module doc term by term;
fastmath is off, so a run is bit-identical to the next.

Array layouts (all float64 unless said):

m is the robot's cable count (the rows of ``anchors``).

- ``y`` (13 + 2m,): p_c (3), v_c (3), q = [w, x, y, z] (4), ω in frame P (3), L_w (m), L̇_w (m)
  (L_w from index `LW`, L̇_w from `LW` + m).
- ``drives`` (5, m): rows `TAU` (actual motor torque), `CMD` (saturated command), `BRAKE`
  (slipping brake torque, constant over a step), `LOCKED` (1.0 while the brake clamps the drum),
  `ENABLED` (1.0 while the drive's power stage is on).
- ``model``: the constants, a tuple (params, anchors, points, stiff, damp, contacts,
  dist_axis, dist_coef): ``params`` (`N_PARAMS`,) the scalars at the `P_*` indices;
  ``anchors`` (m, 3) B_i; ``points`` (m, 3) the cables' platform points in frame P from the
  centre of mass; ``stiff``, ``damp`` (m,) per cable (both 0 once broken); ``contacts`` (n, 3)
  the floor contact points, frame P, from the centre of mass; ``dist_axis`` (n,) int64 and
  ``dist_coef`` (n, 3) = [amplitude, 2π / period, phase] of the wave disturbance's sinusoids
  (none: the disturbance is off).
- ``scratch``: the kinematics kernels' outputs, a tuple (R (3, 3), arms R p_i (m, 3), units
  e_i (m, 3), lengths L_i (m,), Aᵀ (6, m)).
- ``stages`` (5, 13 + 2m): k1..k4 of RK4 and a row of zeros; ``torques`` (3, m): the net shaft
  torques at a step's start, middle and end.

Geometry and wrench come from `controller.kinematics` (R of the quaternion, eq. 2, Aᵀ): the
plant evaluates the same formulas as the controller's model, on its own (true) state.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.controller import kinematics as kin
from numba import njit

LW = 13               # the paid-out lengths start here; their rates at LW + m
TAU, CMD, BRAKE, LOCKED, ENABLED = 0, 1, 2, 3, 4

# params indices
P_WEIGHT = 0          # 3: m g (N)
P_INV_MASS = 3
P_INERTIA = 4         # 9: I about the centre of mass, frame P, row-major
P_INERTIA_INV = 13    # 9: I⁻¹
P_WINCH = 22          # 5: r²/J, r/J, b/J, r τ_c/J, 1/(r v_band)
P_FLOOR_ON = 27
P_FLOOR_Z = 28
P_FLOOR_K = 29
P_FLOOR_C = 30
P_FLOOR_MU = 31
P_FLOOR_REACH = 32    # largest distance of a contact point from the centre of mass (m)
P_H = 33              # physics step (s)
P_DECAY_HALF = 34     # exp(−h / 2 T_d) of the torque loop
P_DECAY_FULL = 35     # exp(−h / T_d)
P_BRAKES_ON = 36
P_BRAKE_TORQUE = 37
P_BRAKE_STOP = 38     # |L̇_w| under which a braked drum locks (m/s)
P_DRUM_RADIUS = 39
N_PARAMS = 40

FLOOR_FRICTION_BAND = 0.01   # m/s: regularisation of the floor's Coulomb friction


def n_state(n_cables: int) -> int:
    """Length of the state vector of an ``n_cables`` robot."""
    return LW + 2 * n_cables


def pack_params(weight, inv_mass, inertia, inertia_inv, winch, floor, drive) -> np.ndarray:
    """The `params` vector: ``winch`` = its five coefficients (see `P_WINCH`), ``floor`` =
    (on, z, k, c, μ, reach), ``drive`` = (h, decay half, decay full, brakes on, brake torque,
    stop speed, drum radius)."""
    p = np.zeros(N_PARAMS)
    p[P_WEIGHT:P_WEIGHT + 3] = weight
    p[P_INV_MASS] = inv_mass
    p[P_INERTIA:P_INERTIA + 9] = np.asarray(inertia, dtype=float).ravel()
    p[P_INERTIA_INV:P_INERTIA_INV + 9] = np.asarray(inertia_inv, dtype=float).ravel()
    p[P_WINCH:P_WINCH + 5] = winch
    p[P_FLOOR_ON:P_FLOOR_REACH + 1] = floor
    p[P_H:P_DRUM_RADIUS + 1] = drive
    return p


@njit(cache=True)
def derivative(y, k, hs, t, tau, locked, model, scratch, out, tensions):
    """dy/dt into ``out`` at the stage state ``y + hs·k`` (eqs. 2, 23, 24 plus the winch and
    contact models); the cable tensions there into ``tensions``. ``tau``: net shaft torque of
    motor and brake (N·m, reeling in); drums with ``locked`` set do not accelerate."""
    params, anchors, points, stiff, damp, contacts, dist_axis, dist_coef = model
    rot, arms, units, lengths, at = scratch
    pcx = y[0] + hs * k[0]
    pcy = y[1] + hs * k[1]
    pcz = y[2] + hs * k[2]
    vx = y[3] + hs * k[3]
    vy = y[4] + hs * k[4]
    vz = y[5] + hs * k[5]
    qw = y[6] + hs * k[6]
    qx = y[7] + hs * k[7]
    qy = y[8] + hs * k[8]
    qz = y[9] + hs * k[9]
    wbx = y[10] + hs * k[10]
    wby = y[11] + hs * k[11]
    wbz = y[12] + hs * k[12]
    kin.rotation_from_quaternion_into(qw, qx, qy, qz, rot)
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    # ω in frame B
    wx = r00 * wbx + r01 * wby + r02 * wbz
    wy = r10 * wbx + r11 * wby + r12 * wbz
    wz = r20 * wbx + r21 * wby + r22 * wbz
    # eq. 2 from the centre of mass: arms R (p_i − c), units e_i, lengths L_i
    kin.cable_geometry_into(anchors, points, pcx, pcy, pcz, rot, arms, units, lengths)
    # winch in cable units (L_w = length_at_zero + r θ): L̈_w = r θ̈ =
    # (r² T − r τ − b L̇_w − r τ_c tanh(L̇_w / (r v_band))) / J
    a_t = params[P_WINCH]
    a_m = params[P_WINCH + 1]
    a_v = params[P_WINCH + 2]
    a_c = params[P_WINCH + 3]
    inv_band = params[P_WINCH + 4]
    lwd_at = LW + anchors.shape[0]
    for i in range(anchors.shape[0]):
        lw = y[LW + i] + hs * k[LW + i]
        lwd = y[lwd_at + i] + hs * k[lwd_at + i]
        out[LW + i] = lwd
        stretch = lengths[i] - lw
        tension = 0.0
        if stretch > 0.0:
            ax, ay, az = arms[i, 0], arms[i, 1], arms[i, 2]
            # L̇ = −e · (v_c + ω × a)
            ldot = -(units[i, 0] * (vx + wy * az - wz * ay)
                     + units[i, 1] * (vy + wz * ax - wx * az)
                     + units[i, 2] * (vz + wx * ay - wy * ax))
            tension = stiff[i] * stretch + damp[i] * (ldot - lwd)
            if tension < 0.0:
                tension = 0.0
        tensions[i] = tension
        if locked[i] != 0.0:   # a drum held by its brake does not accelerate
            out[lwd_at + i] = 0.0
        else:
            out[lwd_at + i] = (a_t * tension - a_m * tau[i] - a_v * lwd
                            - a_c * math.tanh(lwd * inv_band))
    # the cables' wrench about the centre of mass: w = Aᵀ T (eq. 23–24's Σ f_i, Σ a_i × f_i)
    kin.structure_into(arms, units, at)
    fx = params[P_WEIGHT]
    fy = params[P_WEIGHT + 1]
    fz = params[P_WEIGHT + 2]
    mx = my = mz = 0.0
    for i in range(anchors.shape[0]):
        ti = tensions[i]
        fx += at[0, i] * ti
        fy += at[1, i] * ti
        fz += at[2, i] * ti
        mx += at[3, i] * ti
        my += at[4, i] * ti
        mz += at[5, i] * ti
    if dist_axis.shape[0] > 0:   # f_ext, m_ext: each axis' sinusoids summed first
        d0 = d1 = d2 = d3 = d4 = d5 = 0.0
        for n in range(dist_axis.shape[0]):
            term = dist_coef[n, 0] * math.sin(dist_coef[n, 1] * t + dist_coef[n, 2])
            axis = dist_axis[n]
            if axis == 0:
                d0 += term
            elif axis == 1:
                d1 += term
            elif axis == 2:
                d2 += term
            elif axis == 3:
                d3 += term
            elif axis == 4:
                d4 += term
            else:
                d5 += term
        fx += d0
        fy += d1
        fz += d2
        mx += d3
        my += d4
        mz += d5
    zf = params[P_FLOOR_Z]
    if params[P_FLOOR_ON] != 0.0 and pcz - params[P_FLOOR_REACH] < zf:
        kf = params[P_FLOOR_K]
        cf = params[P_FLOOR_C]
        mu = params[P_FLOOR_MU]
        for n in range(contacts.shape[0]):
            px, py, pz = contacts[n, 0], contacts[n, 1], contacts[n, 2]
            az = r20 * px + r21 * py + r22 * pz
            depth = zf - pcz - az
            if depth <= 0.0:
                continue
            ax = r00 * px + r01 * py + r02 * pz
            ay = r10 * px + r11 * py + r12 * pz
            pvx = vx + wy * az - wz * ay
            pvy = vy + wz * ax - wx * az
            pvz = vz + wx * ay - wy * ax
            fn = kf * depth - cf * pvz
            if fn <= 0.0:
                continue
            band = FLOOR_FRICTION_BAND
            scale = -mu * fn / math.sqrt(pvx * pvx + pvy * pvy + band * band)
            cfx = scale * pvx
            cfy = scale * pvy
            fx += cfx
            fy += cfy
            fz += fn
            mx += ay * fn - az * cfy
            my += az * cfx - ax * fn
            mz += ax * cfy - ay * cfx
    inv_m = params[P_INV_MASS]
    # Euler's equation in frame P (eq. 24): I ω̇ = Rᵀ m − ω × I ω
    ip = params[P_INERTIA:P_INERTIA + 9]
    hx = ip[0] * wbx + ip[1] * wby + ip[2] * wbz
    hy = ip[3] * wbx + ip[4] * wby + ip[5] * wbz
    hz = ip[6] * wbx + ip[7] * wby + ip[8] * wbz
    ex = r00 * mx + r10 * my + r20 * mz - (wby * hz - wbz * hy)
    ey = r01 * mx + r11 * my + r21 * mz - (wbz * hx - wbx * hz)
    ez = r02 * mx + r12 * my + r22 * mz - (wbx * hy - wby * hx)
    ii = params[P_INERTIA_INV:P_INERTIA_INV + 9]
    out[0] = vx
    out[1] = vy
    out[2] = vz
    # Newton's equation (eq. 23): m a_c = f + m g + f_ext
    out[3] = fx * inv_m
    out[4] = fy * inv_m
    out[5] = fz * inv_m
    # q̇ = ½ q ⊗ (0, ω_P)
    out[6] = -0.5 * (qx * wbx + qy * wby + qz * wbz)
    out[7] = 0.5 * (qw * wbx + qy * wbz - qz * wby)
    out[8] = 0.5 * (qw * wby + qz * wbx - qx * wbz)
    out[9] = 0.5 * (qw * wbz + qx * wby - qy * wbx)
    out[10] = ii[0] * ex + ii[1] * ey + ii[2] * ez
    out[11] = ii[3] * ex + ii[4] * ey + ii[5] * ez
    out[12] = ii[6] * ex + ii[7] * ey + ii[8] * ez


@njit(cache=True)
def update_brakes(y, drives, tensions, params):
    """Stick–slip holding brakes of disabled drives, decided once per step: a braked drum
    locks once slow and lightly loaded (|r T| ≤ brake torque), slips against the brake torque
    beyond. Returns True when a brake changed (the step's first derivative is then stale)."""
    r = params[P_DRUM_RADIUS]
    brake_t = params[P_BRAKE_TORQUE]
    stop_speed = params[P_BRAKE_STOP]
    lwd_at = LW + drives.shape[1]
    changed = False
    for i in range(drives.shape[1]):
        if drives[ENABLED, i] != 0.0:
            if drives[LOCKED, i] != 0.0 or drives[BRAKE, i] != 0.0:
                drives[LOCKED, i] = 0.0
                drives[BRAKE, i] = 0.0
                changed = True
            continue
        load = r * tensions[i]
        if drives[LOCKED, i] != 0.0:
            if abs(load) > brake_t:
                drives[LOCKED, i] = 0.0
                drives[BRAKE, i] = -math.copysign(brake_t, load)
                changed = True
        elif abs(y[lwd_at + i]) <= stop_speed and abs(load) <= brake_t:
            drives[LOCKED, i] = 1.0
            drives[BRAKE, i] = 0.0
            y[lwd_at + i] = 0.0
            changed = True
        else:
            speed = y[lwd_at + i]
            new = -math.copysign(brake_t, speed if speed != 0.0 else load)
            if new != drives[BRAKE, i]:
                drives[BRAKE, i] = new
                changed = True
    return changed


@njit(cache=True)
def run_steps(n, first_step, k1_valid, y, drives, tensions, sensor_state, sensor_alpha,
              stages, torques, model, scratch):
    """``n`` classical RK4 steps of ``params[P_H]`` from step number ``first_step`` (time =
    step × h), in place on ``y``, ``drives`` (torque loop, brakes), ``tensions`` and the
    tension sensors' filter state ``y_s += α (T − y_s)`` (α = ``sensor_alpha``).
    ``stages[0]`` holds the derivative at ``y`` when ``k1_valid`` (the previous step's last
    stage, FSAL); on return it holds the derivative at the new state. The motor torque
    follows its first-order loop exactly over a step; RK4's middle stages see its mid-step
    value, the last stage its end value."""
    params = model[0]
    h = params[P_H]
    h2 = 0.5 * h
    h6 = h / 6.0
    dh = params[P_DECAY_HALF]
    df = params[P_DECAY_FULL]
    brakes = params[P_BRAKES_ON] != 0.0
    k1, k2, k3, k4, zeros = stages[0], stages[1], stages[2], stages[3], stages[4]
    tau_net, tau_half, tau_end = torques[0], torques[1], torques[2]
    tau, cmd, brake, locked = drives[TAU], drives[CMD], drives[BRAKE], drives[LOCKED]
    m = tau.shape[0]
    lwd_at = LW + m
    for s in range(n):
        step = first_step + s
        if brakes and update_brakes(y, drives, tensions, params):
            k1_valid = False
        t = step * h
        for i in range(m):
            # the brake's (constant) torque joins the motor's on the shaft
            tau_net[i] = tau[i] - brake[i]
            tau_half[i] = cmd[i] + (tau[i] - cmd[i]) * dh - brake[i]
            tau[i] = cmd[i] + (tau[i] - cmd[i]) * df
            tau_end[i] = tau[i] - brake[i]
        if not k1_valid:
            derivative(y, zeros, 0.0, t, tau_net, locked, model, scratch, k1, tensions)
        derivative(y, k1, h2, t + h2, tau_half, locked, model, scratch, k2, tensions)
        derivative(y, k2, h2, t + h2, tau_half, locked, model, scratch, k3, tensions)
        derivative(y, k3, h, t + h, tau_end, locked, model, scratch, k4, tensions)
        for j in range(y.shape[0]):
            y[j] = y[j] + h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
        if not step & 15:
            # renormalise q every 16 steps: R is computed scale-free and q̇ is linear in q,
            # so only |q| drifts meanwhile, by RK4's local error ~(|ω| h)⁵ per step
            inv = 1.0 / math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])
            y[6] *= inv
            y[7] *= inv
            y[8] *= inv
            y[9] *= inv
        for i in range(m):
            if locked[i] != 0.0:
                y[lwd_at + i] = 0.0
        derivative(y, zeros, 0.0, (step + 1) * h, tau_end, locked, model, scratch, k1,
                   tensions)
        k1_valid = True
        for i in range(m):
            sensor_state[i] += sensor_alpha * (tensions[i] - sensor_state[i])


@njit(cache=True)
def apply_drive_inputs(drives, command, enabled, limit):
    """A control period's drive inputs into ``drives``: the command saturated at ±``limit``
    for enabled drives; a disabled drive's power stage is off (command and torque 0).
    Returns (finite, stale): nothing is applied unless every command is finite; stale when a
    drive lost its torque (the derivative at the current state no longer holds)."""
    for i in range(command.shape[0]):
        if not math.isfinite(command[i]):
            return False, False
    stale = False
    for i in range(command.shape[0]):
        if enabled[i] != 0.0:
            drives[CMD, i] = min(limit, max(-limit, command[i]))
            drives[ENABLED, i] = 1.0
        else:
            drives[CMD, i] = 0.0
            drives[ENABLED, i] = 0.0
            if drives[TAU, i] != 0.0:
                drives[TAU, i] = 0.0
                stale = True
    return True, stale


#: a truth vector's length beyond its 6 per-cable fields (`truth_into`)
TRUTH_FIXED = 20


@njit(cache=True)
def truth_into(y, com, anchors, points, zero, radius, tensions, tau, mass, time, r, t_mat,
               arms, units, out):
    """The true state into ``out`` (`TRUTH_FIXED` + 6m), the order of sim/truth.py's row
    from its ``time`` on: time, pose X (6), twist [v_O; ω] (6), pose rate [v_O; θ̇] (6),
    then m each of tensions, cable lengths (eq. 2 at the true pose), paid-out lengths, winch
    angles, winch velocities, motor torques, then the mass. O_P = p_c − R c and
    v_O = v_c − ω × R c, with ω = R ω_P in frame B and θ̇ = T(θ)⁻¹ ω. ``com``: c in frame P;
    ``points``: p_i in frame P from O_P; ``r``, ``t_mat`` (3, 3), ``arms``, ``units``
    (m, 3): scratch. R's products are np.dot's (NumPy's `@`, the same BLAS: the same bits)."""
    m = anchors.shape[0]
    kin.rotation_from_quaternion_into(y[6], y[7], y[8], y[9], r)
    rc = np.dot(r, com)
    omega = np.dot(r, y[10:13])
    o0, o1, o2 = omega[0], omega[1], omega[2]
    c0, c1, c2 = rc[0], rc[1], rc[2]
    x, yy, z = y[0] - c0, y[1] - c1, y[2] - c2
    rx, ry, rz = kin.angles_from_rotation(r)
    rates = np.linalg.solve(kin.euler_rate_into(ry, rz, t_mat), omega)
    out[0] = time
    out[1], out[2], out[3], out[4], out[5], out[6] = x, yy, z, rx, ry, rz
    out[7] = y[3] - (o1 * c2 - o2 * c1)
    out[8] = y[4] - (o2 * c0 - o0 * c2)
    out[9] = y[5] - (o0 * c1 - o1 * c0)
    for k in range(3):
        out[10 + k] = omega[k]
        out[13 + k] = out[7 + k]
        out[16 + k] = rates[k]
    at = 19
    kin.cable_geometry_into(anchors, points, x, yy, z, r, arms, units, out[at + m:at + 2 * m])
    lwd = LW + m
    for i in range(m):
        out[at + i] = tensions[i]
        out[at + 2 * m + i] = y[LW + i]
        out[at + 3 * m + i] = (y[LW + i] - zero[i]) / radius
        out[at + 4 * m + i] = y[lwd + i] / radius
        out[at + 5 * m + i] = tau[i]
    out[at + 6 * m] = mass
