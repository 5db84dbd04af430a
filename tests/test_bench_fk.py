"""`cdrpr bench fk` runs end to end on a few samples (timing targets are its job, not a test's)."""

from __future__ import annotations

import json

from cdrpr.tools.cli import main


def test_bench_fk_small_run_reports_every_solver(capsys) -> None:
    code = main(["bench", "fk", "--samples", "20", "--cold-samples", "10", "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code in (0, 1)              # 1 only when a timing target is missed on a busy machine
    solvers = {(r["solver"], r["inputs"]) for r in doc["rows"]}
    assert solvers == {(s, i) for s in ("direct", "ta", "least_squares") for i in ("warm", "cold")}
    for row in doc["rows"]:
        assert row["failures"] == 0
        assert row["median_us"] > 0 and row["p99_us"] >= row["median_us"]
        # quantisation to 0.1 mm: within the Jacobian bound of docs/kinematics.md
        assert row["max_position_error_m"] < 2.1e-4 and row["max_angle_error_rad"] < 1.7e-3
    assert doc["default"] == "direct" and doc["checks"]["no failures"] is True
