"""The experiments (tools/experiments/, `cdrpr experiment`): the Fig. 9–10 trends from the
sweep JSON, the sweep schema, tensions within limits in the six single-axis runs, the static
experiments' results and the CLI's errors. The closed-loop runs are shortened (the step's
rise is over within 0.5 s; the six motions' first seconds) to keep the whole file fast; the
full `cdrpr experiment all` is a manual run (docs/experiments.md)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from cdrpr.controller.supervisor import State
from cdrpr.tools.cli import main
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.experiments import plots
from cdrpr.tools.experiments.common import (
    Case,
    parallel_map,
    run_case,
    run_plans,
    step_metrics,
    write_json,
)
from cdrpr.tools.experiments.six_directions import plan_six_directions
from cdrpr.tools.experiments.sweeps import sweep_cases, sweep_doc
from cdrpr.tools.experiments.table3 import convergence_doc, table3_doc

SWEEP_KEYS = {"rise_time_s", "overshoot_pct", "settling_time_s", "rms_position_mm"}
AFTER_STEP_S = 1.5


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """One small c3 sweep and one small q3 sweep (the ends and the middle of each range) in
    one process pool, written as the experiment writes them and read back. Fig. 10's base
    case (c3 = 25, q3 = 8) is Fig. 9's c3 = 25 run: it is run once and used by both."""
    out = tmp_path_factory.mktemp("exp")
    c3 = sweep_cases("c3", [15.0, 25.0, 40.0], after_step_s=AFTER_STEP_S)
    q3 = sweep_cases("q3", [16.0, 28.0], after_step_s=AFTER_STEP_S)
    assert dict(c3[1].gains) == dict(sweep_cases("q3", [8.0])[0].gains)
    results = parallel_map(run_case, c3 + q3, jobs=2, name="test sweeps")
    docs = {}
    for parameter, values, res in (("c3", [15.0, 25.0, 40.0], results[:3]),
                                   ("q3", [8.0, 16.0, 28.0], [results[1], *results[3:]])):
        path = write_json(out / f"{parameter}-sweep.json", sweep_doc(parameter, values, res))
        docs[parameter] = json.loads(path.read_text())
    png = plots.step_sweep(results[:3], ["15", "25", "40"], "c3", out / "c3.png")
    assert png.stat().st_size > 10_000
    return docs


@pytest.mark.parametrize("parameter", ["c3", "q3"])
def test_sweep_json_schema(sweeps: dict[str, dict], parameter: str) -> None:
    doc = sweeps[parameter]
    assert [r[parameter] for r in doc["runs"]] == sorted(r[parameter] for r in doc["runs"])
    for run in doc["runs"]:
        assert SWEEP_KEYS | {parameter} <= set(run)
        for key in SWEEP_KEYS:
            v = run[key]
            assert v is None or (isinstance(v, float) and math.isfinite(v)), (key, v)
        assert run["rise_time_s"] is not None and 0.0 < run["rise_time_s"] < 1.5
        assert run["overshoot_pct"] >= 0.0 and run["rms_position_mm"] > 0.0
        assert run["exit"] == "completed"
        assert run["tension_min_n"] >= 5.0 - 1e-9 and run["tension_max_n"] <= 120.0 + 1e-9


def test_fig9_higher_c3_rises_faster(sweeps: dict[str, dict]) -> None:
    rise = [r["rise_time_s"] for r in sweeps["c3"]["runs"]]
    assert all(a > b for a, b in itertools.pairwise(rise)), rise
    assert rise[0] > 1.3 * rise[-1], rise


def test_fig10_higher_q3_rises_faster(sweeps: dict[str, dict]) -> None:
    rise = [r["rise_time_s"] for r in sweeps["q3"]["runs"]]
    assert all(a > b for a, b in itertools.pairwise(rise)), rise


def test_six_directions_tensions_stay_within_limits(tmp_path: Path) -> None:
    doc = run_plans([plan_six_directions(tmp_path, duration_s=3.0)], jobs=2)[0]
    assert [r["trajectory"] for r in doc["runs"]] == ["sway", "surge", "heave", "pitch",
                                                     "roll", "yaw"]
    for run in doc["runs"]:
        t = run["tension"]
        assert t["within_limits"], run
        assert t["min_n"] >= t["limit_min_n"] and t["max_n"] <= t["limit_max_n"], run
        assert run["tracking_estimate"]["samples"] > 0, run
    for name in ("sway", "roll"):
        assert (tmp_path / "six-directions" / f"{name}.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "six-directions" / "six-directions.json").read_text())
    assert len(saved["runs"]) == 6


def test_step_metrics_of_a_synthetic_response() -> None:
    """The metrics' arithmetic on a known first-order step: rise 10→90 % = τ·ln 9."""
    from cdrpr.tools.experiments.common import CaseResult

    tau, dt = 0.2, 0.005
    t = np.arange(0.0, 6.0, dt)
    step_at = 1.0
    y = np.where(t < step_at, -1.19, -1.04 - 0.15 * np.exp(-(t - step_at) / tau))
    n = t.size
    des = np.zeros((n, 6))
    des[:, 2] = np.where(t < step_at, -1.19, -1.04)
    truth = des.copy()
    truth[:, 2] = y
    res = CaseResult(case=Case(label="synthetic", trajectory="heave-step"), t=t,
                     state=np.full(n, int(State.TRACKING), dtype=np.int8), desired=des,
                     estimate=truth,
                     truth=truth, tensions_cmd=np.zeros((n, 8)), lengths=np.zeros((n, 8)),
                     tracking_start_t=0.0, step_time=step_at, exit="completed", events=[],
                     report={}, wall_s=0.0)
    m = step_metrics(res)
    assert m["rise_time_s"] == pytest.approx(tau * math.log(9.0), abs=2 * dt)
    assert m["settling_time_s"] == pytest.approx(tau * math.log(50.0), abs=2 * dt)
    assert m["overshoot_pct"] == 0.0


def test_table3_rows_reproduce_and_both_methods_agree() -> None:
    doc = table3_doc(load_config())
    assert len(doc["rows"]) == 6
    for row in doc["rows"]:
        for method in ("direct", "ta"):
            assert row[method]["converged"]
            assert row[method]["max_abs_ik_minus_row_mm"] < 0.5   # the 1 mm rounding
        assert row["methods_agree_mm"] < 1e-3


def test_fk_convergence_printed_misses_corrected_converges() -> None:
    doc = convergence_doc(load_config())
    for row in doc["rows"]:
        assert row["printed"]["position_error_mm"][-1] > 50.0       # eq. 10's bias and worse
        assert row["corrected"]["converged"] and row["corrected_from_home"]["converged"]
        assert row["corrected_from_home"]["position_error_mm"][-1] < 1e-3
        assert row["corrected_from_home"]["iterations"] <= 10


def test_oracle_and_joint_space_feedback_track(tmp_path: Path) -> None:
    """The comparison's two extra schemes run the loop's hooks: a short hold each."""
    for feedback in ("oracle", "joint"):
        res = run_case(Case(label=feedback, trajectory="hold", preset="paper-heave-step",
                            feedback=feedback, duration_s=1.5))
        assert res.exit == "completed", res.events
        rows = res.tracking
        if feedback == "oracle":   # the estimate the controller used is the truth
            np.testing.assert_array_equal(res.estimate[rows], res.truth[rows])
        assert res.report["tracking"]["max_position_mm"] < 1.0


def test_cli_unknown_experiment_is_one_line_exit_2(capsys: pytest.CaptureFixture) -> None:
    assert main(["experiment", "fig-99"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fig-99" in err[0] and "c3-sweep" in err[0]


def test_cli_bad_jobs_and_config(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    assert main(["experiment", "table3", "--jobs", "0"]) == 2
    assert "--jobs" in capsys.readouterr().err
    assert main(["experiment", "table3", "--config", str(tmp_path / "none.yaml")]) == 2
    assert "--config" in capsys.readouterr().err


def test_cli_table3_writes_json_and_figure(tmp_path: Path, capsys: pytest.CaptureFixture
                                           ) -> None:
    assert main(["experiment", "table3", "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "table3" / "table3.json").read_text())
    assert len(doc["rows"]) == 6
    assert (tmp_path / "table3" / "table3.png").stat().st_size > 10_000
    assert "table3" in capsys.readouterr().out
