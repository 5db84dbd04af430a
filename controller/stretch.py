"""Cable-stretch compensation: the geometric cable lengths from the drum lengths and the
tensions, for FK and the cable monitor's length test.

The encoders measure the paid-out (drum) length L_w; an elastic cable under tension T is longer
than that by its stretch, L_geo = L_w + T/k (the plant's cable law T = k·(L_geo − L_w) read
backwards, docs/plant.md). Eq. (2)'s lengths, which FK inverts, are the geometric ones, so

    L̂_geo,i = L_w,i + T̂_i / k_i,   T̂_i = u_i + clip(T_meas,i − u_i, −B, B)   (clipped at 0)

with T_meas the tension sensor's reading where its frame of this cycle is fresh, and the
commanded tension u otherwise (a stale sensor falls back to the command: the drives are
torque-controlled, the command is what the cable carries to within friction and the winch's
inertia). B (``max_deviation_n``) bounds how far a reading may pull the estimate away from the
command: a failed sensor (a dead cell reading 0, a gain fault reading 10×) then moves a length by
at most B/k, 0.1 mm at the defaults, the size of the uncompensated error; an intact sensor stays
within a few newtons of the command (winch friction, the drums' inertia, the wave load). B is
``winch.stretch_max_deviation`` (default 20 N, the paper's prototype): a robot with kN tensions
sets it above its winches' friction and inertia forces (config/crane_8.yaml: 300 N), else the
estimate follows the command instead of the cable and the loop goes unstable.

Why it matters (docs/control.md, "Stability without winch friction"): without it the commanded
tension feeds straight into the measured pose, L_w = L_geo − u/k; the loop then sees the 1.1 kg
of reflected drum mass per cable instead of the platform above the cable–drum resonance
(70–95 Hz), and the translational gains, scaled by the platform's 16.6 kg, are an order of
magnitude too high there for a 200 Hz loop: only the winches' Coulomb friction kept it stable.

``k_i = 0`` turns cable i's compensation off (its drum length is used as it is). Pure and
allocation-free per call: the result lives in a preallocated array.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.config.robot import STRETCH_MAX_DEVIATION_N
from numba import njit


@njit(cache=True)
def _geometric_into(drum_lengths: np.ndarray, measured: np.ndarray, fresh: np.ndarray,
                    commanded: np.ndarray, compliance: np.ndarray, bound: float,
                    tensions: np.ndarray, lengths: np.ndarray) -> None:
    """T̂ = max(0, u + fresh·clip(T_meas − u, −B, B)) into ``tensions``, L̂ = L_w + T̂/k into
    ``lengths``."""
    for i in range(drum_lengths.shape[0]):
        dev = measured[i] - commanded[i]
        if dev < -bound:
            dev = -bound
        if dev > bound:
            dev = bound
        t = (dev if fresh[i] else 0.0) + commanded[i]
        if t < 0.0:
            t = 0.0
        tensions[i] = t
        lengths[i] = t * compliance[i] + drum_lengths[i]


class CableStretch:
    """Drum lengths + tensions → geometric lengths (module docstring). One per loop."""

    def __init__(self, stiffness: np.ndarray, *,
                 max_deviation_n: float = STRETCH_MAX_DEVIATION_N
                 ) -> None:
        k = np.array(stiffness, dtype=float)
        if k.ndim != 1 or k.size == 0:
            raise ValueError(f"stiffness: must be one value per cable, got shape {k.shape}")
        if not np.all(np.isfinite(k)) or np.any(k < 0.0):
            raise ValueError(f"stiffness: every entry must be finite and >= 0 N/m (0: off), "
                             f"got {k.tolist()}")
        if not (math.isfinite(max_deviation_n) and max_deviation_n >= 0.0):
            raise ValueError(f"max_deviation_n: must be finite and >= 0 N, got "
                             f"{max_deviation_n!r}")
        self.n = k.size
        # rows of one block (one argument for the fused estimate, controller/estimate.py):
        # 1/k (m/N), T̂ of the last call (N), L̂_geo of the last call (m)
        self.block = np.zeros((3, self.n))
        self.compliance, self.tensions, self.lengths = self.block
        np.divide(1.0, k, out=self.compliance, where=k > 0.0)
        self.enabled = bool(np.any(k > 0.0))
        self.max_deviation_n = float(max_deviation_n)
