"""The reference trajectories' compiled kernels (controller/trajectory.py): the minimum-jerk
profile and the multi-sine motion of the section 5 motions and the wave, each once, with the
batched forms the offline checks and plots use. Scalar math, into the caller's arrays."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def smoothstep5(s: float) -> tuple[float, float, float]:
    """Minimum-jerk profile on s ∈ [0, 1]: (h, dh/ds, d²h/ds²), h = 10s³ − 15s⁴ + 6s⁵
    (h, h′, h″ vanish at both ends: a C² join)."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    return (s2 * s * (10.0 + s * (-15.0 + 6.0 * s)),
            30.0 * s2 * (1.0 - s) * (1.0 - s),
            60.0 * s * (1.0 - s) * (1.0 - 2.0 * s))


@njit(cache=True)
def _smoothstep5_many_into(s: np.ndarray, out: np.ndarray) -> None:
    """`smoothstep5` at each of ``s`` (N,) into the columns h, dh/ds, d²h/ds² of ``out``."""
    for i in range(s.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = smoothstep5(s[i])


@njit(cache=True)
def _multisine_envelope(tau: float, ramp_s: float, motion_s: float
                        ) -> tuple[float, float, float]:
    """The C² envelope e(τ) of `MultiSineTrajectory` and its first two derivatives: rising by
    `smoothstep5` over ``ramp_s``, falling over the last ``ramp_s`` of ``motion_s``."""
    r = ramp_s
    if tau < r:
        h, dh, ddh = smoothstep5(tau / r)
        return h, dh / r, ddh / (r * r)
    left = motion_s - tau
    if left < r:
        h, dh, ddh = smoothstep5(left / r)
        return h, -dh / r, ddh / (r * r)
    return 1.0, 0.0, 0.0


@njit(cache=True)
def _multisine_into(tau: float, centre: np.ndarray, components: np.ndarray, ramp_s: float,
                    motion_s: float, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray) -> None:
    """`MultiSineTrajectory`'s motion τ s after the blend: X = centre + e(τ)·y on each
    component's axis, y = Σ A sin(ωτ + φ), with Ẋ and Ẍ by the product rule, into the caller's
    (6,) arrays. ``components``: rows (axis, A, ω, φ), each axis's rows together."""
    for k in range(6):
        pos[k] = centre[k]
        vel[k] = 0.0
        acc[k] = 0.0
    if tau >= motion_s:
        return
    e, de, dde = _multisine_envelope(tau, ramp_s, motion_s)
    n = components.shape[0]
    i = 0
    while i < n:
        axis = int(components[i, 0])
        y = dy = ddy = 0.0
        while i < n and int(components[i, 0]) == axis:
            amp, w, ph = components[i, 1], components[i, 2], components[i, 3]
            arg = w * tau + ph
            s = math.sin(arg)
            c = math.cos(arg)
            y += amp * s
            dy += amp * w * c
            ddy -= amp * w * w * s
            i += 1
        # (e·y)' = e'y + e y', (e·y)'' = e''y + 2e'y' + e y''
        pos[axis] = centre[axis] + e * y
        vel[axis] = de * y + e * dy
        acc[axis] = dde * y + 2.0 * de * dy + e * ddy


@njit(cache=True)
def _multisine_many_into(taus: np.ndarray, centre: np.ndarray, components: np.ndarray,
                         ramp_s: float, motion_s: float, pos: np.ndarray, vel: np.ndarray,
                         acc: np.ndarray) -> None:
    """`_multisine_into` at each of ``taus`` (N,), into rows of the (N, 6) arrays."""
    for i in range(taus.shape[0]):
        _multisine_into(taus[i], centre, components, ramp_s, motion_s, pos[i], vel[i], acc[i])
