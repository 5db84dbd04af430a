"""The controller's estimate stage of one cycle in one compiled call: cable-stretch
compensation (controller/stretch.py), the cable monitor's per-cable screen
(controller/fault_monitor.py), the warm FK solve (controller/fk.py, eq. 3 by LM) and the pose
rate's dirty derivative (controller/velocity.py), each kernel called as it is, in the order the
loop calls them, on the loop's preallocated buffers — the same arithmetic, without the Python
glue between four calls.

The call stops and says where whenever the rest is for Python: a screen that found a suspect
cable or an implausible reading, incomplete encoders, no warm start (no pose yet, or the
tetrahedron method), or a warm solve that did not end on an accepted pose.
"""

from __future__ import annotations

import numpy as np
from cdrpr.controller.fault_monitor import _screen
from cdrpr.controller.fk import _SOLVED, _warm_solve
from cdrpr.controller.stretch import _geometric_into
from cdrpr.controller.velocity import _pose_rate_into
from numba import njit

# `_estimate_step`'s stages
SCREENED, INCOMPLETE, COLD, FK_DONE, ESTIMATED, ESTIMATED_NO_RATE = range(6)


@njit(cache=True)
def _estimate_step(drum: np.ndarray, measured: np.ndarray, tension_fresh: np.ndarray,
                   commanded: np.ndarray, compliance: np.ndarray, bound: float,
                   stretch_on: bool, stretch_tensions: np.ndarray, stretch_lengths: np.ndarray,
                   monitor: bool, drive_states: np.ndarray, enabled: int, watched: np.ndarray,
                   bad: np.ndarray, limits: np.ndarray, collapsed: np.ndarray, dead: np.ndarray,
                   implausible: np.ndarray, mean_meas: np.ndarray, mean_cmd: np.ndarray,
                   low: np.ndarray, complete: bool, warm: bool, anchors: np.ndarray,
                   points: np.ndarray, pose: np.ndarray, tol: float, max_iterations: int,
                   vec: np.ndarray, lens: np.ndarray, mats_n: np.ndarray, mats6: np.ndarray,
                   scratch: np.ndarray, arms: np.ndarray, units: np.ndarray, at: np.ndarray,
                   trace: np.ndarray, limit_ss: float, side: np.ndarray, rate_on: bool,
                   previous: np.ndarray, rate: np.ndarray, alpha: float, gain: float,
                   pose_rate: np.ndarray) -> tuple[int, int, bool, int, int, int, float]:
    """Returns (stage, n_low, high, outcome, LM code, iterations, cost). ``watched`` receives
    the fresh readings of enabled drives; ``pose`` is the warm start and, at `ESTIMATED*`, the
    new pose; ``pose_rate`` the new rate at `ESTIMATED` (``rate_on``: the filter runs on)."""
    if stretch_on:
        _geometric_into(drum, measured, tension_fresh, commanded, compliance, bound,
                        stretch_tensions, stretch_lengths)
        lengths = stretch_lengths
    else:
        lengths = drum
    if monitor:
        for i in range(watched.shape[0]):
            watched[i] = tension_fresh[i] and drive_states[i] == enabled
        n_low, high = _screen(commanded, measured, watched, bad, limits, collapsed, dead,
                              implausible, mean_meas, mean_cmd, low)
        if n_low > 0 or high:
            return SCREENED, n_low, high, 0, 0, 0, 0.0
    if not complete:
        return INCOMPLETE, 0, False, 0, 0, 0, 0.0
    if not warm:
        return COLD, 0, False, 0, 0, 0, 0.0
    code, lm_code, iterations, cost = _warm_solve(anchors, points, lengths, pose, tol,
                                                  max_iterations, vec, lens, mats_n, mats6,
                                                  scratch, arms, units, at, trace, limit_ss,
                                                  side)
    if code != _SOLVED:
        return FK_DONE, 0, False, code, lm_code, iterations, cost
    for k in range(6):
        pose[k] = vec[0, k]
    if not rate_on or not _pose_rate_into(pose, previous, rate, alpha, gain):
        return ESTIMATED_NO_RATE, 0, False, code, lm_code, iterations, cost
    for k in range(6):
        pose_rate[k] = rate[k]
    return ESTIMATED, 0, False, code, lm_code, iterations, cost
