"""Sensor models of the emulated prototype: absolute encoders and tension load cells.

Pure state machines driven by the plant; all randomness comes from the plant's seeded
`numpy.random.Generator`, so two runs with the same seed read the same values.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.sim.config import EncoderParams, TensionSensorParams


class AbsoluteEncoders:
    """Multi-turn absolute encoders on the winch drums, one per cable.

    Reading: ``counts = round((L_w − length_at_zero) / metres_per_count)`` of the paid-out
    length L_w, the inverse of the controller's ``L = length_at_zero + metres_per_count · counts``.
    Optional jitter of ±``noise_counts`` counts (uniform integers).
    """

    def __init__(self, metres_per_count: np.ndarray, length_at_zero: np.ndarray,
                 params: EncoderParams, rng: np.random.Generator) -> None:
        self._inv_scale = 1.0 / np.asarray(metres_per_count, dtype=float)
        self._zero = np.asarray(length_at_zero, dtype=float).copy()
        self._noise = params.noise_counts
        self._rng = rng

    def read(self, paid_out: np.ndarray) -> np.ndarray:
        """Integer counts (int64, shape (8,)) of the paid-out lengths (m)."""
        counts = np.rint((paid_out - self._zero) * self._inv_scale).astype(np.int64)
        if self._noise:
            counts += self._rng.integers(-self._noise, self._noise + 1, size=counts.shape)
        return counts


class TensionSensors:
    """Load cells: first-order low-pass of the true tension, constant offset, white noise,
    saturation to the cell's range [0, full_scale].

    The filter runs at the physics rate with the exact discretisation
    ``y += (1 − exp(−2π f_c dt)) (T − y)``: the plant's compiled step applies it to `state`
    with the gain `alpha`; noise and offset are added at each reading.
    """

    def __init__(self, params: TensionSensorParams, dt: float, initial: np.ndarray,
                 rng: np.random.Generator) -> None:
        fc = params.cutoff_hz
        self.alpha = 1.0 if fc <= 0.0 else 1.0 - math.exp(-2.0 * math.pi * fc * dt)
        self.state = np.array(initial, dtype=float)   # the filter's output (N), per cell
        # one offset for every cell, or one per cell
        self._offset = np.broadcast_to(np.asarray(params.offset, dtype=float),
                                       self.state.shape).copy()
        self._std = params.noise_std
        self._full_scale = params.full_scale
        self._rng = rng

    def read(self) -> np.ndarray:
        """The sensors' output (N), a fresh array."""
        out = self.state + self._offset
        if self._std > 0.0:
            out += self._rng.normal(0.0, self._std, size=out.shape)
        np.maximum(out, 0.0, out=out)
        np.minimum(out, self._full_scale, out=out)
        return out
