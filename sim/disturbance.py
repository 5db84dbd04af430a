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

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The sinusoids for the compiled plant: axis (n,) int64 and [A, 2π/T, φ] (n, 3)."""
        axis = np.array([a for a, _, _, _ in self._terms], dtype=np.int64)
        coef = np.array([c[1:] for c in self._terms], dtype=float).reshape(-1, 3)
        return axis, coef

    def wrench(self, t: float) -> np.ndarray:
        """The disturbance wrench [fx, fy, fz, mx, my, mz] at ``t`` as a fresh (6,) array."""
        w = np.zeros(6)
        for axis, amp, omega, phase in self._terms:
            w[axis] += amp * math.sin(omega * t + phase)
        return w
