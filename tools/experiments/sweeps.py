"""Figs. 9 and 10: the heave step (z −1.19 → −1.04 m) under the paper's gains with one gain
swept — c3 (the sliding surface's heave slope, Fig. 9: 15…40, Q = 8) or q3 (the reaching law's
heave rate, Fig. 10: 8…28, c3 = 25). K = 2, Δ = 5, Ce = 15 elsewhere, no disturbance estimate
(the paper has none).

The paper's step is a true step of 150 mm: the first cycles ask for far more than the tension
limits give, so the commanded tensions saturate and the platform moves at up to ~1 m/s. The
run's tracking-error and speed watchdogs (50 mm, 1 m/s by default) would stop it at once; the
experiment raises them (`STEP_SAFETY`) — it studies the response, not the supervisor.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from cdrpr.controller.control_config import PAPER_PRESETS
from cdrpr.controller.trajectory import PRE_STEP_HOLD_S
from cdrpr.tools.experiments import plots
from cdrpr.tools.experiments.common import (
    BLEND_S,
    Case,
    CaseResult,
    Plan,
    out_dir,
    step_metrics,
    write_results_json,
)

C3_VALUES = (15.0, 20.0, 25.0, 30.0, 35.0, 40.0)
Q3_VALUES = (8.0, 12.0, 16.0, 20.0, 25.0, 28.0)
STEP_SAFETY: tuple[tuple[str, float], ...] = (
    ("max_position_error_m", 0.30), ("max_speed_m_s", 3.0), ("infeasible_cycles", 10**6))


def sweep_cases(parameter: str, values: tuple[float, ...] | list[float], *,
                config_path: str | None = None, rrd_dir: Path | None = None,
                after_step_s: float | None = None) -> list[Case]:
    """The heave-step cases of Fig. 9 (``parameter="c3"``) or Fig. 10 (``"q3"``); the run
    ends ``after_step_s`` after the step (None: the trajectory's 10 s, as the figures)."""
    duration = (None if after_step_s is None
                else BLEND_S + PRE_STEP_HOLD_S + float(after_step_s))
    base = PAPER_PRESETS["paper-heave-step"]
    cases = []
    for v in values:
        c_e = np.array(base.c_e, dtype=float)
        q = np.array(base.q, dtype=float)
        if parameter == "c3":
            c_e[2] = v
        elif parameter == "q3":
            c_e[2] = 25.0
            q[2] = v
        else:
            raise ValueError(f"parameter: unknown {parameter!r} (known: c3, q3)")
        label = f"{parameter}={v:g}"
        rrd = str(rrd_dir / f"{parameter}-{v:g}.rrd") if rrd_dir is not None else None
        cases.append(Case(label=label, trajectory="heave-step", preset="paper-heave-step",
                          gains=(("c_e", tuple(c_e.tolist())), ("q", tuple(q.tolist()))),
                          disturbance_estimate=False, safety=STEP_SAFETY,
                          config_path=config_path, rrd=rrd, duration_s=duration))
    return cases


def sweep_doc(parameter: str, values: tuple[float, ...] | list[float],
              results: list[CaseResult]) -> dict[str, Any]:
    """The sweep's JSON: ``{"runs": [{parameter, rise_time_s, overshoot_pct,
    settling_time_s, rms_position_mm, ...}, ...], ...}``."""
    runs = []
    for v, res in zip(values, results, strict=True):
        runs.append({parameter: float(v), "exit": res.exit, **step_metrics(res),
                     "tension_min_n": float(res.tensions_cmd[res.state >= 2].min()),
                     "tension_max_n": float(res.tensions_cmd[res.state >= 2].max()),
                     "wall_s": res.wall_s})
    base = results[0].extra["gains"] if results else {}
    return {
        "experiment": f"{parameter}-sweep",
        "figure": "Fig. 9" if parameter == "c3" else "Fig. 10",
        "trajectory": "heave-step",
        "parameter": parameter,
        "gains": {k: v for k, v in base.items() if k in ("k", "delta")},
        "disturbance_estimate": False,
        "metrics": {"rise_time_s": "10 % → 90 % of the step, s",
                    "overshoot_pct": "peak beyond the target, % of the step",
                    "settling_time_s": "last exit from the ±2 % band, s after the step "
                                       "(null: not settled within the run)",
                    "rms_position_mm": "RMS of |X_d − X| (true pose) from the step to the end"},
        "times_from": "the step: trajectory step_time after tracking start",
        "safety_overrides": dict(STEP_SAFETY),
        "runs": runs,
    }


def plan_sweep(parameter: str, out: Path, *, values: list[float] | None = None,
               config_path: str | None = None, rrd: bool = False,
               after_step_s: float | None = None) -> Plan:
    """One sweep's runs; its finish writes ``<out>/<parameter>-sweep/`` (JSON and PNG)."""
    name = f"{parameter}-sweep"
    d = out_dir(out, name)
    vals = list(values) if values is not None else list(
        C3_VALUES if parameter == "c3" else Q3_VALUES)
    cases = sweep_cases(parameter, vals, config_path=config_path,
                        rrd_dir=d if rrd else None, after_step_s=after_step_s)

    def finish(results: list[CaseResult]) -> dict[str, Any]:
        doc = sweep_doc(parameter, vals, results)
        write_results_json(d / f"{name}.json", doc, results)
        title = ("Fig. 9: heave step, surface slope c3 (Q = 8)" if parameter == "c3"
                 else "Fig. 10: heave step, reaching rate q3 (c3 = 25)")
        plots.step_sweep(results, [f"{parameter} = {v:g}" for v in vals], title,
                         d / f"{name}.png")
        doc["files"] = [str(d / f"{name}.json"), str(d / f"{name}.png")]
        return doc

    return Plan(name, cases, finish, d / f"{name}.json")

