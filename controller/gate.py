"""The command gate, the last stage before the hardware's write: every commanded tension and
every drive torque passes it.

Tensions: the change per cycle limited to ``safety.tension_rate_limit_n_per_cycle`` (Δ), then
clipped into [u_min, u_max]. Torques: τ = r·u plus the winch's friction/inertia feed-forward
(controller/winch.py), with the same limits in torque — the whole torque's change per cycle at
most r·Δ (the feed-forward gets what the tension's own change leaves of it) and τ within
r·[u_min, u_max], the drives' window that the codec enforces besides. While the drives are
not asked on (``ctx.drives_on``: before the start-up enables them, after the stop disabled
them) every torque is 0.
"""

from __future__ import annotations

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.winch import WinchTorques
from numba import njit


@njit(cache=True)
def _tensions_into(u: np.ndarray, step: float, lo: np.ndarray, hi: np.ndarray,
                   cmd: np.ndarray) -> None:
    """``cmd`` ← ``u`` within ``cmd`` ± ``step``, then within [``lo``, ``hi``]: NumPy's
    ``minimum(maximum(u, cmd − step), cmd + step)`` then ``minimum(maximum(·, lo), hi)`` to
    the bit (its comparisons: the first operand wins a tie and a NaN propagates)."""
    for i in range(u.shape[0]):
        c = cmd[i]
        x = u[i]
        b = c - step
        x = x if (x >= b or x != x) else b
        b = c + step
        x = x if (x <= b or x != x) else b
        b = lo[i]
        x = x if (x >= b or x != x) else b
        b = hi[i]
        x = x if (x <= b or x != x) else b
        cmd[i] = x


@njit(cache=True)
def _torques_into(u: np.ndarray, u_sent: np.ndarray, feedforward: np.ndarray,
                  ff_sent: np.ndarray, radius: float, step: float, with_ff: bool,
                  tau_min: np.ndarray, tau_max: np.ndarray, out: np.ndarray) -> None:
    """τ = r·u (+ the feed-forward limited to the torque change r·Δ − r·|u − u_sent| leaves,
    the sum kept within [τ_min, τ_max]) into ``out``; ``u_sent``/``ff_sent`` become this
    cycle's tension and effective feed-forward."""
    for i in range(u.shape[0]):
        tau = u[i] * radius
        if with_ff:
            room = radius * step - radius * abs(u[i] - u_sent[i])
            if room < 0.0:
                room = 0.0
            f = feedforward[i]
            if f < ff_sent[i] - room:
                f = ff_sent[i] - room
            if f > ff_sent[i] + room:
                f = ff_sent[i] + room
            tau += f
            if tau < tau_min[i]:
                tau = tau_min[i]
            if tau > tau_max[i]:
                tau = tau_max[i]
            ff_sent[i] = tau - u[i] * radius
        u_sent[i] = u[i]
        out[i] = tau


class CommandGate:
    """The limits above on the context's commanded tensions ``ctx.u_cmd`` and torques."""

    def __init__(self, ctx: LoopContext, step_n: float, winch: WinchTorques) -> None:
        self.ctx = ctx
        self.step = float(step_n)
        self.winch = winch
        self.radius = winch.radius
        self._tau_min = ctx.u_min * self.radius
        self._tau_max = ctx.u_max * self.radius
        self._u_sent = ctx.u_cmd.copy()
        self._ff_sent = np.zeros_like(ctx.u_cmd)
        self.torques_nm = np.zeros_like(ctx.u_cmd)

    def reset(self, u: np.ndarray) -> None:
        """Start from tensions ``u`` (within the limits): nothing was sent before them."""
        self.ctx.u_cmd[:] = u
        self._u_sent[:] = u
        self._ff_sent[:] = 0.0

    def tensions(self, u: np.ndarray) -> None:
        """``ctx.u_cmd`` ← ``u`` rate-limited, then clipped into [u_min, u_max]."""
        ctx = self.ctx
        _tensions_into(u, self.step, ctx.u_min, ctx.u_max, ctx.u_cmd)

    def torques(self) -> np.ndarray:
        """This cycle's drive torques (N·m at the drum) for ``ctx.u_cmd``: `torques_nm`."""
        ctx, out = self.ctx, self.torques_nm
        _torques_into(ctx.u_cmd, self._u_sent, self.winch.feedforward, self._ff_sent,
                      self.radius, self.step, self.winch.enabled, self._tau_min,
                      self._tau_max, out)
        if not ctx.drives_on:
            out[:] = 0.0
        return out
