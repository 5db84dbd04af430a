"""The viewer layout sent with every recording: the 3D scene beside tabs of time series."""

from __future__ import annotations

import rerun.blueprint as rrb
from cdrpr.controller import telemetry_scene as sc

_AXIS_TITLES = {"x": "sway x (m)", "y": "surge y (m)", "z": "heave z (m)",
                "rx": "pitch rx (deg)", "ry": "roll ry (deg)", "rz": "yaw rz (deg)"}


def build_blueprint() -> rrb.Blueprint:
    """Scene on the left; on the right tabs: pose per axis, errors, tensions and lengths,
    control internals (sliding variables, timing, supervisor state, events), the devices
    (drive torque actual and state, every node's heartbeat age and NMT state)."""
    pose = rrb.Grid(
        *(rrb.TimeSeriesView(origin=f"pose/{axis}", name=_AXIS_TITLES[axis]) for axis in sc.AXES),
        grid_columns=2, name="pose",
    )
    errors = rrb.Vertical(
        rrb.TimeSeriesView(origin=sc.ERROR_POSITION, name="position error vs desired (mm)"),
        rrb.TimeSeriesView(origin=sc.ERROR_ANGLE, name="angle error vs desired (deg)"),
        name="errors",
    )
    cables = rrb.Vertical(
        rrb.TimeSeriesView(origin=sc.TENSION, name="tensions (N): commanded, measured, limits"),
        rrb.TimeSeriesView(origin=sc.CABLE_LENGTH, name="cable lengths (m)"),
        name="cables",
    )
    control = rrb.Grid(
        rrb.TimeSeriesView(origin=sc.SLIDING, name="sliding variables S"),
        rrb.TimeSeriesView(origin=sc.TIMING, name="cycle timing (µs)"),
        rrb.StateTimelineView(origin=sc.STATE, name="supervisor state"),
        rrb.TextLogView(origin=sc.EVENTS, name="events"),
        grid_columns=2, name="control",
    )
    devices = rrb.Grid(
        rrb.TimeSeriesView(origin=sc.DRIVE_TORQUE, name="drive torque actual 0x6077 (N·m)"),
        rrb.TimeSeriesView(origin=sc.DRIVE_STATE, name="drive CiA 402 state"),
        rrb.TimeSeriesView(origin=sc.HEARTBEAT_AGE, name="heartbeat age (ms)"),
        rrb.TimeSeriesView(origin=sc.NMT_STATE, name="NMT state (heartbeat)"),
        grid_columns=2, name="devices",
    )
    scene = rrb.Spatial3DView(origin=sc.WORLD, name="robot")
    return rrb.Blueprint(
        rrb.Horizontal(scene, rrb.Tabs(pose, errors, cables, control, devices),
                       column_shares=[2, 3]),
        collapse_panels=False,
    )
