"""The pose rate X̂̇ = [ẋ, ẏ, ż, ṙx, ṙy, ṙz] (Euler-angle rates, the controller's coordinates)
for the sliding surface, from the FK poses of consecutive cycles, filtered.

Choice: differentiate consecutive FK poses (default, ``source="pose"``), not the length rates
through the Jacobian. The FK pose is the least-squares fit of the eight lengths, so to first
order X̂_k − X̂_{k−1} = J⁺(L_k − L_{k−1}) — the Jacobian route's very estimate — without a 6×m
least-squares solve per cycle (the pose Jacobian and its least-squares solve cost ~0.2 ms per
cycle on the 2-core development machine, for no new information), and it yields exactly
the rates of the coordinates the controller differences against its reference.
Either way the raw difference is noise: 0.1 mm of encoder quantisation at 200 Hz is 2 cm/s
of length rate per count, so it is filtered by a first-order low-pass (the "dirty
derivative" s/(τs + 1), τ = 1/(2π f_c), discretised with the exact pole exp(−dt/τ)); it passes
a ramp's rate exactly once settled and lags by about τ. ``source="jacobian"`` gives the
other route, L̇ filtered the same way and mapped by the least-squares inverse of the pose
Jacobian at the current pose (eq. 2's J_X, `RobotModel.pose_jacobian`), for comparison.
"""

from __future__ import annotations

import math

import numpy as np
from cdrpr.controller.model import RobotModel
from numba import njit

SOURCES = ("pose", "jacobian")
DEFAULT_CUTOFF_HZ = 20.0


@njit(cache=True)
def _pose_rate_into(sample: np.ndarray, previous: np.ndarray, rate: np.ndarray, alpha: float,
                    gain: float) -> bool:
    """The dirty derivative's step on a pose: rate ← rate·α + gain·(X − X_prev) (an angle
    difference wrapped to [−π, π): an angle that wrapped by 2π did not turn by 2π), X_prev ← X.
    A non-finite sample changes nothing and returns False."""
    total = 0.0
    for i in range(6):
        total += sample[i]
    if not math.isfinite(total):
        return False
    pi, two_pi = math.pi, 2.0 * math.pi
    for i in range(6):
        d = sample[i] - previous[i]
        if i >= 3:
            m = np.fmod(d + pi, two_pi)             # Python's float %: (d + π) mod 2π
            if m < 0.0:
                m += two_pi
            d = m - pi
        rate[i] = rate[i] * alpha + gain * d
        previous[i] = sample[i]
    return True


class VelocityEstimator:
    """Filtered pose-rate estimate (module docstring). Call ``update`` once per cycle."""

    def __init__(self, model: RobotModel, dt: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ, *,
                 source: str = "pose") -> None:
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt: must be a positive finite number of seconds, got {dt!r}")
        if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < 0.5 / dt):
            raise ValueError(f"cutoff_hz: must be in (0, {0.5 / dt:g}) Hz (Nyquist at dt = "
                             f"{dt:g} s), got {cutoff_hz!r}")
        if source not in SOURCES:
            raise ValueError(f"source: unknown {source!r}, expected one of {', '.join(SOURCES)}")
        self.model = model
        self.dt = dt
        self.cutoff_hz = cutoff_hz
        self.source = source
        self._alpha = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        self._gain = (1.0 - self._alpha) / dt
        self._previous: np.ndarray | None = None
        self._rate = np.zeros(6 if source == "pose" else model.n_cables)

    def reset(self, pose: np.ndarray) -> None:
        """Start again at rest at ``pose`` (the next update differences against it)."""
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose: expected 6 finite numbers, got {pose!r}")
        self._previous = pose.copy() if self.source == "pose" else self.model.lengths(pose)
        self._rate[:] = 0.0

    def update(self, pose: np.ndarray, lengths: np.ndarray, steps: int = 1) -> np.ndarray:
        """The filtered rate (6,) after this cycle's FK ``pose`` and measured ``lengths``,
        ``steps`` periods after the previous sample (more than 1 after a stall skipped cycles:
        the same filter discretised over the longer interval, so the rate does not jump).

        The first call without a ``reset`` starts at rest at ``pose``. A non-finite sample (a
        failed FK's NaN pose) raises ValueError and leaves the state as it was: the caller
        decides what a missed cycle means, the filter is not poisoned."""
        if self.source == "pose":
            if self._previous is not None and type(pose) is np.ndarray:
                alpha, gain = self._coefficients(steps)
                if _pose_rate_into(pose, self._previous, self._rate, alpha, gain):
                    return self._rate.copy()
            pose = np.asarray(pose, dtype=float)
            sample = pose
        else:
            pose = np.asarray(pose, dtype=float)
            sample = np.asarray(lengths, dtype=float)
        values = sample.tolist()
        if not math.isfinite(sum(values)):
            what = "pose" if self.source == "pose" else "lengths"
            raise ValueError(f"{what}: not finite: {values}")
        if self._previous is None:
            self._previous = sample.copy()
        if self.source == "pose":   # the first sample: at rest
            alpha, gain = self._coefficients(steps)
            _pose_rate_into(np.array(sample), self._previous, self._rate, alpha, gain)
            return self._rate.copy()
        alpha, gain = self._coefficients(steps)
        delta = sample - self._previous
        self._rate *= alpha
        self._rate += gain * delta
        self._previous[:] = sample
        jx = self.model.pose_jacobian(pose)
        return np.linalg.lstsq(jx, self._rate, rcond=None)[0]

    def _coefficients(self, steps: int) -> tuple[float, float]:
        """(pole, gain) of the dirty derivative over ``steps`` periods: exp(−n·dt/τ) and
        (1 − pole)/(n·dt)."""
        if steps == 1:
            return self._alpha, self._gain
        if not (type(steps) is int and steps > 1):
            raise ValueError(f"steps: must be a whole number of periods >= 1, got {steps!r}")
        alpha = self._alpha ** steps
        return alpha, (1.0 - alpha) / (steps * self.dt)
