"""Table 3 of the paper (the cable lengths measured at six single-axis poses) and Fig. 6 (the
FK's error per Levenberg–Marquardt iteration).

``table3``: each row solved cold by both FK methods (``direct``, ``ta``), IK (eq. 2) of the
pose back, the residuals against the row.

``fk-convergence``: from the initial estimate, the pose error per iteration against the
least-squares pose of the row's lengths, for
* the paper's method as printed (§2.4's λ_init, eqs. 4–8 with eqs. 5 and 7 as printed, LM on
  the four edges, eqs. 10–11; `controller/fk_paper.py`),
* the same with the two trilateration terms of eqs. 5 and 7 fixed (``printed=False``),
* ours as corrected (`controller/fk_tetrahedron.py`: LM on all six corner distances, Kabsch,
  then LM on the eight lengths), from the closed-form cold-start pose (``corrected``) and,
  to show it from decimetres away like the paper's λ_init, from the home pose
  (``corrected_from_home``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from cdrpr.controller.fk import DEFAULT_MAX_ITERATIONS, DEFAULT_TOL, ForwardKinematics
from cdrpr.controller.fk_direct import DirectLM
from cdrpr.controller.fk_paper import PrintedTetrahedron
from cdrpr.controller.fk_tetrahedron import Tetrahedron
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.model import RobotModel
from cdrpr.tools.config_loader import Config
from cdrpr.tools.experiments import plots
from cdrpr.tools.experiments.common import out_dir, write_json

# Table 3 of the paper (m): the cable lengths 1..8 measured in each direction of motion.
TABLE3: dict[str, tuple[float, ...]] = {
    "swaying": (1.317, 1.279, 1.274, 1.423, 1.423, 1.274, 1.279, 1.317),
    "surging": (1.379, 1.240, 1.240, 1.379, 1.360, 1.309, 1.309, 1.360),
    "heaving": (1.177, 1.066, 1.066, 1.177, 1.177, 1.066, 1.066, 1.177),
    "pitching": (1.336, 1.251, 1.251, 1.336, 1.401, 1.301, 1.301, 1.401),
    "rolling": (1.371, 1.283, 1.264, 1.367, 1.367, 1.264, 1.283, 1.371),
    "yawing": (1.374, 1.271, 1.275, 1.362, 1.374, 1.271, 1.275, 1.362),
}
COLD_DAMPING = 1e-3


def geodesic_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (°) of the rotation between the orientations of poses ``a`` and ``b``."""
    r = rotation(*a[3:]) @ rotation(*b[3:]).T
    return math.degrees(math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(r)) - 1.0)))))


def table3_doc(cfg: Config) -> dict[str, Any]:
    """Every row: the pose by each method, IK back, residuals (mm)."""
    model = RobotModel(cfg.robot)
    rows = []
    for name, lengths in TABLE3.items():
        ell = np.array(lengths)
        row: dict[str, Any] = {"row": name, "lengths_m": list(lengths)}
        for method in ("direct", "ta"):
            res = ForwardKinematics(model, method).solve(ell)
            back = model.lengths(res.pose) if res.converged else np.full(ell.size, np.nan)
            diff = (back - ell) * 1e3
            row[method] = {
                "converged": res.converged, "iterations": res.iterations,
                "pose": res.pose.tolist(), "rms_residual_mm": res.residual_m * 1e3,
                "ik_minus_row_mm": diff.tolist(),
                "max_abs_ik_minus_row_mm": float(np.max(np.abs(diff))),
            }
        a, b = np.array(row["direct"]["pose"]), np.array(row["ta"]["pose"])
        row["methods_agree_mm"] = float(np.linalg.norm(a[:3] - b[:3]) * 1e3)
        rows.append(row)
    return {"experiment": "table3", "rows": rows,
            "note": "lengths as printed (rounded to 1 mm); IK of the least-squares pose "
                    "reproduces each row within the rounding"}


def convergence_doc(cfg: Config) -> dict[str, Any]:
    """Per Table 3 row: position (mm) and angle (°) error per LM iteration for each method."""
    model = RobotModel(cfg.robot)
    fk = ForwardKinematics(model)
    rows = []
    for name, lengths in TABLE3.items():
        ell = np.array(lengths)
        ref = fk.solve(ell).pose
        row: dict[str, Any] = {"row": name, "reference_pose": ref.tolist()}
        for key, printed in (("printed", True), ("printed_eqs_5_7_fixed", False)):
            pt = PrintedTetrahedron(model, printed=printed)
            trace: list[dict] = []
            out = pt.solve(ell, trace=trace)
            poses = [pt.pose(pt.apexes(np.array(t["lambdas"]), ell))[0] for t in trace]
            row[key] = _errors(poses, ref) | {"converged": out.converged,
                                              "iterations": out.iterations}
        tet = Tetrahedron(model, DirectLM(model.anchors, model.cable_points, tol=DEFAULT_TOL,
                                          max_iterations=DEFAULT_MAX_ITERATIONS),
                          tol=DEFAULT_TOL, max_iterations=DEFAULT_MAX_ITERATIONS)
        home = np.array(cfg.robot.home_pose, dtype=float)
        for key, start in (("corrected", fk.coarse_pose(ell)), ("corrected_from_home", home)):
            trace = []
            out = tet.run(ell, start.tolist(), damping=COLD_DAMPING, trace=trace)
            poses = [start]
            stages = ["start"]
            for t in trace:
                if t["stage"] == "ta":
                    pts = tet.apexes(t["lambdas"], ell.tolist())[0]
                    poses.append(np.array(tet.fit(pts)))
                else:
                    poses.append(np.array(t["pose"]))
                stages.append(t["stage"])
            row[key] = _errors(poses, ref) | {"converged": out.converged,
                                              "iterations": out.iterations, "stages": stages}
        rows.append(row)
    return {"experiment": "fk-convergence", "figure": "Fig. 6",
            "error_against": "the least-squares pose of the row's eight lengths",
            "rows": rows}


def _errors(poses: list[np.ndarray], ref: np.ndarray) -> dict[str, list[float]]:
    return {"position_error_mm": [float(np.linalg.norm(p[:3] - ref[:3]) * 1e3) for p in poses],
            "angle_error_deg": [geodesic_deg(p, ref) for p in poses]}


def run_table3(cfg: Config, out: Path) -> dict[str, Any]:
    d = out_dir(out, "table3")
    doc = table3_doc(cfg)
    write_json(d / "table3.json", doc)
    fig, ax = plt.subplots(figsize=(10, 4))
    width = 0.8 / len(doc["rows"])
    for j, row in enumerate(doc["rows"]):
        ax.bar(np.arange(8) + (j - len(doc["rows"]) / 2 + 0.5) * width,
               row["direct"]["ik_minus_row_mm"], width, label=row["row"])
    ax.axhline(0.5, color="k", ls="--", lw=0.8)
    ax.axhline(-0.5, color="k", ls="--", lw=0.8)
    ax.set(title="Table 3: IK of the FK pose minus the printed lengths (±0.5 mm rounding dashed)",
           xlabel="cable", ylabel="mm")
    ax.set_xticks(np.arange(8), [str(i + 1) for i in range(8)])
    ax.legend(fontsize=8, ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(d / "table3.png", dpi=plots.DPI)
    plt.close(fig)
    doc["files"] = [str(d / "table3.json"), str(d / "table3.png")]
    return doc


def run_fk_convergence(cfg: Config, out: Path) -> dict[str, Any]:
    d = out_dir(out, "fk-convergence")
    doc = convergence_doc(cfg)
    write_json(d / "fk-convergence.json", doc)
    plots.fk_convergence(doc["rows"], d / "fk-convergence.png")
    doc["files"] = [str(d / "fk-convergence.json"), str(d / "fk-convergence.png")]
    return doc
