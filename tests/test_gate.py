"""The command gate: tensions rate-limited then clipped; torques r·u plus the winch
feed-forward within r·[u_min, u_max] and with the whole torque's change per cycle within r·Δ;
0 for a drive that is off."""

from __future__ import annotations

import dataclasses

import numpy as np
from cdrpr.controller.context import LoopContext
from cdrpr.controller.gate import CommandGate
from cdrpr.controller.winch import WinchTorques
from cdrpr.tools.config_loader import load_config

CFG = load_config(None)
DT = 0.005
STEP = 10.0


def _gate() -> tuple[CommandGate, LoopContext, WinchTorques]:
    robot = CFG.robot
    f = dataclasses.replace(robot.winch_friction, feedforward=True)
    robot = dataclasses.replace(robot, winch_friction=f)
    ctx = LoopContext(robot, DT)
    winch = WinchTorques(robot, DT)
    gate = CommandGate(ctx, STEP, winch)
    ctx.drives_on = True
    return gate, ctx, winch


def test_tensions_are_rate_limited_then_clipped() -> None:
    gate, ctx, _ = _gate()
    start = np.full(ctx.n_cables, 30.0)
    gate.reset(start)
    want = start + np.linspace(-25.0, 25.0, ctx.n_cables)
    gate.tensions(want)
    assert np.all(np.abs(ctx.u_cmd - start) <= STEP)
    np.testing.assert_array_equal(ctx.u_cmd, np.clip(want, start - STEP, start + STEP))
    for _ in range(100):
        gate.tensions(np.full(ctx.n_cables, 1e6))
    np.testing.assert_array_equal(ctx.u_cmd, ctx.u_max)


def test_torque_is_r_u_plus_the_feedforward_when_no_limit_binds() -> None:
    gate, ctx, winch = _gate()
    gate.reset(np.full(ctx.n_cables, 40.0))
    winch.feedforward[:] = np.linspace(-0.05, 0.05, ctx.n_cables)
    out = gate.torques()
    np.testing.assert_array_equal(out, ctx.u_cmd * winch.radius + winch.feedforward)


def test_torques_stay_in_the_drives_window() -> None:
    gate, ctx, winch = _gate()
    r = winch.radius
    gate.reset(ctx.u_min.copy())
    winch.feedforward[:] = -5.0           # pulls below r·u_min
    for _ in range(50):                   # the rate limit lets it get there, the window not
        out = gate.torques()
        assert np.all(out >= ctx.u_min * r - 1e-15)
    gate.reset(ctx.u_max.copy())
    winch.feedforward[:] = 5.0
    for _ in range(50):
        out = gate.torques()
        assert np.all(out <= ctx.u_max * r + 1e-15)


def test_the_feedforward_does_not_bypass_the_rate_limit() -> None:
    gate, ctx, winch = _gate()
    r = winch.radius
    gate.reset(np.full(ctx.n_cables, 50.0))
    before = gate.torques().copy()
    winch.feedforward[:] = 1.0            # a jump of 1 N·m: more than r·Δ = 0.3 N·m
    after = gate.torques().copy()
    np.testing.assert_allclose(after - before, r * STEP, rtol=1e-12)
    # with the tension itself moving by the whole step, the feed-forward cannot move at all
    gate.tensions(ctx.u_cmd + 2 * STEP)
    moved = gate.torques().copy()
    np.testing.assert_allclose(moved - after, r * STEP, rtol=1e-9)
    # once the tension holds still the feed-forward catches up by r·Δ a cycle
    nxt = gate.torques()
    np.testing.assert_allclose(nxt - moved, r * STEP, rtol=1e-9)


def test_drives_not_asked_on_get_zero_torque() -> None:
    gate, ctx, _ = _gate()
    gate.reset(np.full(ctx.n_cables, 30.0))
    assert np.all(gate.torques() > 0.0)
    ctx.drives_on = False     # before the start-up enables them, after the stop disabled them
    assert np.all(gate.torques() == 0.0)


def test_the_tension_gate_is_numpys_clip_arithmetic_to_the_bit() -> None:
    gate, ctx, _ = _gate()
    rng = np.random.default_rng(7)
    for _ in range(200):
        u = rng.uniform(-50.0, 400.0, ctx.n_cables)
        u[rng.integers(ctx.n_cables)] = ctx.u_cmd[0] + STEP   # a tie with the rate limit
        cmd = ctx.u_cmd.copy()
        want = np.minimum(np.maximum(u, cmd - STEP), cmd + STEP)
        want = np.minimum(np.maximum(want, ctx.u_min), ctx.u_max)
        gate.tensions(u)
        np.testing.assert_array_equal(ctx.u_cmd, want)
