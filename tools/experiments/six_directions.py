"""Figs. 11–16: the six single-axis motions (sway, surge, heave, pitch, roll, yaw) about the
raised home pose, each with the paper's own gains for that experiment (the ``paper-*``
presets, section 5), no disturbance estimate (the paper has none), winch friction on: the
desired against the tracked pose, the cable lengths, the commanded tensions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from cdrpr.controller.supervisor import State
from cdrpr.controller.trajectory import AXIS_MOTIONS
from cdrpr.tools.experiments import plots
from cdrpr.tools.experiments.common import (
    Case,
    CaseResult,
    Plan,
    out_dir,
    write_results_json,
)

DIRECTIONS = ("sway", "surge", "heave", "pitch", "roll", "yaw")


def direction_cases(*, config_path: str | None = None, rrd_dir: Path | None = None,
                    duration_s: float | None = None,
                    directions: tuple[str, ...] = DIRECTIONS) -> list[Case]:
    return [Case(label=name, trajectory=name, preset="paper", disturbance_estimate=False,
                 config_path=config_path, duration_s=duration_s,
                 rrd=str(rrd_dir / f"{name}.rrd") if rrd_dir is not None else None)
            for name in directions]


def direction_summary(res: CaseResult) -> dict[str, Any]:
    """Tracking errors (the run report's, after its settling window) and tension extremes."""
    rep = res.report
    on = res.state >= State.RAMP
    cmd = res.tensions_cmd[on]
    lo = float(np.min(res.extra["tension_min"]))
    hi = float(np.max(res.extra["tension_max"]))
    return {
        "trajectory": res.case.trajectory,
        "figure": AXIS_MOTIONS[res.case.trajectory].figure,
        "preset": f"paper-{res.case.trajectory}",
        "gains": res.extra["gains"],
        "exit": res.exit,
        "tracking": rep["tracking"],
        "tracking_estimate": rep["tracking_estimate"],
        "settling_s": rep["settling_s"],
        "tension": {"min_n": float(cmd.min()), "max_n": float(cmd.max()),
                    "limit_min_n": lo, "limit_max_n": hi,
                    "within_limits": bool(cmd.min() >= lo and cmd.max() <= hi)},
        "events": [e for e in res.events if e["kind"] not in ("nodes", "enabled")],
        "wall_s": res.wall_s,
    }


def plan_six_directions(out: Path, *, config_path: str | None = None, rrd: bool = False,
                        duration_s: float | None = None) -> Plan:
    d = out_dir(out, "six-directions")
    cases = direction_cases(config_path=config_path, rrd_dir=d if rrd else None,
                            duration_s=duration_s)

    def finish(results: list[CaseResult]) -> dict[str, Any]:
        files = []
        for res in results:
            m = AXIS_MOTIONS[res.case.trajectory]
            title = f"{m.figure}: {res.case.trajectory}, paper-{res.case.trajectory} gains"
            files.append(str(plots.tracking_panels(res, m.axis, title,
                                                   d / f"{res.case.trajectory}.png")))
        doc = {"experiment": "six-directions", "figures": "Figs. 11–16",
               "runs": [direction_summary(r) for r in results]}
        write_results_json(d / "six-directions.json", doc, results)
        doc["files"] = [str(d / "six-directions.json"), *files]
        return doc

    return Plan("six-directions", cases, finish, d / "six-directions.json")

