"""`cdrpr bench plant` runs end to end on a few periods (timing targets are its job, not a
test's): the contract fields and the plant's period figures."""

from __future__ import annotations

import json

from cdrpr.tools.cli import main


def test_bench_plant_small_run_reports_the_plant_and_its_baselines(capsys) -> None:
    code = main(["bench", "plant", "--steps", "200", "--baseline-steps", "10", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0
    assert doc["steps"] == 200 and doc["steps_per_period"] == 10
    plant = doc["results"]["plant"]
    assert plant["rtf"] > 0 and plant["p99_us"] >= plant["median_us"] > 0
    # a period of 10 steps per call: its figures are the per-step ones times 10
    assert abs(plant["period"]["median_us"] - 10 * plant["median_us"]) < 1e-6 * plant["median_us"]
    assert set(doc["results"]) == {"plant", "numpy-rk4", "solve_ivp-rk45"}
    assert doc["results"]["plant"]["ratio_to_plant"] == 1.0
    assert doc["drift_mm_after_run"] < 0.1 and doc["max_eigen_step"] < 2.8
