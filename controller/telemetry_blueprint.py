"""The viewer layout sent with every recording: the 3D scene beside tabs of time series."""

from __future__ import annotations

import rerun.blueprint as rrb
from cdrpr.controller import telemetry_scene as sc

_AXIS_TITLES = {"x": "sway x (m)", "y": "surge y (m)", "z": "heave z (m)",
                "rx": "pitch rx (deg)", "ry": "roll ry (deg)", "rz": "yaw rz (deg)"}


def build_blueprint() -> rrb.Blueprint:
    """Scene on the left; on the right tabs: pose per axis, errors, tensions and lengths,
    control internals (sliding variables, timing, supervisor state, events)."""
    pose = rrb.Grid(
        *(rrb.TimeSeriesView(origin=f"pose/{axis}", name=_AXIS_TITLES[axis]) for axis in sc.AXES),
        grid_columns=2, name="pose",
    )
    errors = rrb.Grid(
        rrb.TimeSeriesView(origin=sc.ERROR_POSITION["truth"], name="true − desired (mm)"),
        rrb.TimeSeriesView(origin=sc.ERROR_ANGLE["truth"], name="true − desired (deg)"),
        rrb.TimeSeriesView(origin=sc.ERROR_POSITION["estimate"], name="estimate − desired (mm)"),
        rrb.TimeSeriesView(origin=sc.ERROR_ANGLE["estimate"], name="estimate − desired (deg)"),
        grid_columns=2, name="errors",
    )
    cables = rrb.Vertical(
        rrb.TimeSeriesView(origin="tension", name="tensions (N), limits"),
        rrb.TimeSeriesView(origin=sc.CABLE_LENGTH, name="cable lengths (m)"),
        name="cables",
    )
    control = rrb.Grid(
        rrb.TimeSeriesView(origin=sc.SLIDING, name="sliding variables S"),
        rrb.TimeSeriesView(origin="timing", name="cycle timing (µs)"),
        rrb.StateTimelineView(origin=sc.STATE, name="supervisor state"),
        rrb.TextLogView(origin=sc.EVENTS, name="events"),
        grid_columns=2, name="control",
    )
    scene = rrb.Spatial3DView(origin=sc.WORLD, name="robot")
    return rrb.Blueprint(
        rrb.Horizontal(scene, rrb.Tabs(pose, errors, cables, control), column_shares=[2, 3]),
        collapse_panels=False,
    )
