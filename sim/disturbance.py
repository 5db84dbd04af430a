"""The external disturbance on the end-effector: wave-induced force and moment (f_ext, m_ext of
eqs. 23-24) as a sum of sinusoids per axis, in frame B, applied at the centre of mass."""

from __future__ import annotations

import math

import numpy as np
from cdrpr.sim.config import DisturbanceParams


class WaveDisturbance:
    """``w_ext,k(t) = Σ A sin(2π t / T + φ)`` over the components on axis k (0..2: force, N;
    3..5: moment, N·m). Off (all zero) unless ``enabled`` and with components."""

    def __init__(self, params: DisturbanceParams) -> None:
        self.active = params.enabled and bool(params.components)
        self._terms = tuple((c.axis, c.amplitude, 2.0 * math.pi / c.period, c.phase)
                            for c in params.components) if self.active else ()
        self._w = [0.0] * 6

    def wrench_list(self, t: float) -> list[float]:
        """[fx, fy, fz, mx, my, mz] at time ``t`` (a list reused between calls)."""
        w = self._w
        for k in range(6):
            w[k] = 0.0
        for axis, amp, omega, phase in self._terms:
            w[axis] += amp * math.sin(omega * t + phase)
        return w

    def wrench(self, t: float) -> np.ndarray:
        """The disturbance wrench at ``t`` as a fresh (6,) array."""
        return np.array(self.wrench_list(t))
