"""A study the paper could not make: the same trajectories and the same emulated plant under
three feedback schemes, with winch friction on and off —

* ``fk``: task-space SMC on the FK pose from the measured cable lengths (the paper's scheme);
* ``joint``: joint-space PID on each cable's length with a model feed-forward
  (controller/joint_space.py; no FK in the loop);
* ``oracle``: the same SMC on the emulator's true pose and pose rate (evaluation only).

The SMC runs use each trajectory's paper preset with the disturbance estimate on (so every
scheme has integral action against friction). Budget: each single-axis trajectory is cut to
its blend, its amplitude ramp and one full period (`COMPARISON_DURATION_S` of tracking) —
six trajectories × three schemes × two friction settings = 36 runs of ~2000 cycles.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cdrpr.controller.trajectory import AXIS_PERIOD_S, AXIS_RAMP_S
from cdrpr.tools.experiments import plots
from cdrpr.tools.experiments.common import (
    BLEND_S,
    FEEDBACKS,
    Case,
    CaseResult,
    Plan,
    out_dir,
    write_results_json,
)
from cdrpr.tools.experiments.six_directions import DIRECTIONS

COMPARISON_DURATION_S = 1.875 + AXIS_RAMP_S + AXIS_PERIOD_S   # blend of 0.15 m + ramp + period
_ROUTINE = ("nodes", "enabled", "complete", "stopped")


def _routine(event: dict[str, Any]) -> bool:
    """A start-up or end-of-run event, not a fault (a ``tracking`` event is also the
    tracking-error watchdog's kind)."""
    return event["kind"] in _ROUTINE or (event["kind"] == "tracking"
                                         and "tracking starts" in event["detail"])


SCHEME_NAMES = {"fk": "(a) SMC, FK feedback", "joint": "(b) joint-space PID",
                "oracle": "(c) SMC, true pose (oracle)"}


def comparison_cases(*, trajectories: tuple[str, ...] = DIRECTIONS,
                     feedbacks: tuple[str, ...] = FEEDBACKS,
                     duration_s: float = COMPARISON_DURATION_S,
                     config_path: str | None = None) -> list[Case]:
    cases = []
    for tr in trajectories:
        for fb in feedbacks:
            for friction in (True, False):
                cases.append(Case(label=f"{tr} {fb} friction {'on' if friction else 'off'}",
                                  trajectory=tr, preset="paper", disturbance_estimate=True,
                                  feedback=fb, friction=friction, duration_s=duration_s,
                                  config_path=config_path))
    return cases


def comparison_row(res: CaseResult) -> dict[str, Any]:
    tk = res.report["tracking"] or {}
    fault = next((e for e in res.events if not _routine(e)), None)
    return {
        "trajectory": res.case.trajectory, "feedback": res.case.feedback,
        "scheme": SCHEME_NAMES[res.case.feedback], "friction": res.case.friction,
        "exit": res.exit,
        "rms_position_mm": tk.get("rms_position_mm"), "max_position_mm": tk.get("max_position_mm"),
        "rms_angle_deg": tk.get("rms_angle_deg"), "max_angle_deg": tk.get("max_angle_deg"),
        "tension_min_n": res.report["tension"]["min_n"],
        "tension_max_n": res.report["tension"]["max_n"],
        "reason": f"{fault['kind']}: {fault['detail']}" if fault is not None else None,
        "fault_after_s": (fault["t"] - res.tracking_start_t) if fault is not None else None,
        "wall_s": res.wall_s,
    }


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """The RMS errors as a Markdown table: one line per trajectory, a column pair per scheme
    and friction setting (position mm / angle °); a run that did not complete is marked."""
    schemes = [f for f in FEEDBACKS if any(r["feedback"] == f for r in rows)]
    trajs = list(dict.fromkeys(r["trajectory"] for r in rows))
    head = ["trajectory"] + [f"{SCHEME_NAMES[s]}, friction {'on' if f else 'off'}"
                             for s in schemes for f in (True, False)]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for tr in trajs:
        cells = [tr]
        for s in schemes:
            for f in (True, False):
                hit = [r for r in rows if r["trajectory"] == tr and r["feedback"] == s
                       and r["friction"] == f]
                cells.append(_cell(hit[0]) if hit else "—")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _cell(r: dict[str, Any]) -> str:
    why = (r["reason"] or r["exit"]).split(":")[0]
    at = f" at {r['fault_after_s']:.1f} s" if r["fault_after_s"] is not None else ""
    if r["rms_position_mm"] is None:
        return f"stopped: {why}{at}"
    s = f"{r['rms_position_mm']:.2f} mm / {r['rms_angle_deg']:.3f}°"
    return s if r["exit"] == "completed" else f"{s}, then stopped: {why}{at}"


def plan_feedback_comparison(out: Path, *, config_path: str | None = None,
                             trajectories: tuple[str, ...] = DIRECTIONS,
                             duration_s: float = COMPARISON_DURATION_S) -> Plan:
    d = out_dir(out, "feedback-comparison")
    cases = comparison_cases(trajectories=trajectories, duration_s=duration_s,
                             config_path=config_path)

    def finish(results: list[CaseResult]) -> dict[str, Any]:
        rows = [comparison_row(r) for r in results]
        table = markdown_table(rows)
        doc = {"experiment": "feedback-comparison",
               "preset": "paper (each trajectory's), disturbance estimate on",
               "joint_space_gains": _joint_gains(),
               "duration_s": duration_s, "blend_s": BLEND_S,
               "settling_s": results[0].report["settling_s"] if results else None,
               "rows": rows, "table_markdown": table}
        write_results_json(d / "feedback-comparison.json", doc, results)
        (d / "feedback-comparison.md").write_text(table)
        plots.comparison_bars(rows, d / "feedback-comparison.png")
        doc["files"] = [str(d / n) for n in ("feedback-comparison.json",
                                             "feedback-comparison.md",
                                             "feedback-comparison.png")]
        return doc

    return Plan("feedback-comparison", cases, finish, d / "feedback-comparison.json")


def _joint_gains() -> dict[str, Any]:
    import dataclasses

    from cdrpr.controller.joint_space import JointGains
    return dataclasses.asdict(JointGains())
