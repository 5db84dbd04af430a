"""Sensor models of the emulated prototype: absolute encoders and tension load cells.

Pure state machines driven by the plant; all randomness comes from the plant's seeded
`numpy.random.Generator`, so two runs with the same seed read the same values.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.sim.config import EncoderParams, TensionSensorParams
from numba import njit


@njit(cache=True)
def counts_of(paid_out: np.ndarray, zero: np.ndarray, inv_scale: np.ndarray) -> np.ndarray:
    """round((L_w − length_at_zero) / metres_per_count) per cable, half to even (np.rint),
    as int64: NumPy's ``rint((paid_out − zero) · inv_scale)``, the same operations."""
    out = np.empty(paid_out.shape[0], dtype=np.int64)
    for i in range(paid_out.shape[0]):
        out[i] = np.int64(np.rint((paid_out[i] - zero[i]) * inv_scale[i]))
    return out


@njit(cache=True)
def cell_output(state: np.ndarray, offset: np.ndarray, noisy: bool, noise: np.ndarray,
                full_scale: float) -> np.ndarray:
    """state + offset (+ noise when ``noisy``) within [0, full_scale]: NumPy's ``maximum``
    then ``minimum`` to the bit (the first operand wins a tie and a NaN propagates)."""
    out = np.empty(state.shape[0])
    for i in range(state.shape[0]):
        x = state[i] + offset[i]
        if noisy:
            x = x + noise[i]
        x = x if (x >= 0.0 or x != x) else 0.0
        x = x if (x <= full_scale or x != x) else full_scale
        out[i] = x
    return out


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
        """Integer counts (int64, shape (m,)) of the paid-out lengths (m)."""
        counts = counts_of(paid_out, self._zero, self._inv_scale)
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
        self._full_scale = float(params.full_scale)
        self._rng = rng

    def read(self) -> np.ndarray:
        """The sensors' output (N), a fresh array."""
        noisy = self._std > 0.0
        noise = (self._rng.normal(0.0, self._std, size=self.state.shape) if noisy
                 else self.state)
        return cell_output(self.state, self._offset, noisy, noise, self._full_scale)
