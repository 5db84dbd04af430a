"""The experiments' figures (matplotlib, Agg: no display needed), laid out like the paper's
panels: the desired against the tracked pose, the cable lengths, the tensions with their
limits."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from cdrpr.tools.experiments.common import CaseResult

AXIS_NAMES = ("swaying x (m)", "surging y (m)", "heaving z (m)", "pitching rx (°)",
              "rolling ry (°)", "yawing rz (°)")
DPI = 90


def _scale(axis: int) -> float:
    return 1.0 if axis < 3 else 180.0 / math.pi


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def flagged(label: str, res: CaseResult) -> str:
    """A curve's label, with "ABORTED" when its run was stopped by a signal (cut short)."""
    return f"{label} (ABORTED: cut short)" if res.exit == "aborted" else label


def step_sweep(results: Sequence[CaseResult], labels: Sequence[str], title: str,
               path: Path, axis: int = 2, window_s: float = 10.0) -> Path:
    """Figs. 9–10: the heave response of every run of a sweep against the ideal step, from
    1 s before the step, with a zoom on the first 2 s and each run's cable-1 tension."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), gridspec_kw={"width_ratios": [2, 1, 1]})
    ax, zoom, ten = axes
    first = True
    for res, label in zip(results, labels, strict=True):
        if res.step_time is None:
            continue
        t_step = res.tracking_start_t + res.step_time
        rows = res.tracking
        t = res.t[rows] - t_step
        keep = (t >= -1.0) & (t <= window_s)
        t, rows = t[keep], rows[keep]
        if first:
            for a in (ax, zoom):
                a.plot(t, res.desired[rows, axis], "r-", lw=1.6, label="ideal")
            first = False
        for a in (ax, zoom):
            a.plot(t, res.truth[rows, axis], lw=1.0, label=flagged(label, res))
        ten.plot(t, res.tensions_cmd[rows, 0], lw=0.9, label=flagged(label, res))
    ax.set(title=title, xlabel="time after the step (s)", ylabel=AXIS_NAMES[axis])
    zoom.set(title="first 2 s", xlabel="time after the step (s)", xlim=(-0.2, 2.0))
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    if results:
        lo, hi = results[0].extra["tension_min"][0], results[0].extra["tension_max"][0]
        ten.axhline(lo, color="k", ls="--", lw=0.8)
        ten.axhline(hi, color="k", ls="--", lw=0.8)
    ten.set(title="cable 1 commanded tension (limits dashed)", xlabel="time after the step (s)",
            ylabel="N", xlim=(-0.2, 2.0))
    for a in axes:
        a.grid(alpha=0.3)
    return _save(fig, path)


def tracking_panels(res: CaseResult, axis: int, title: str, path: Path) -> Path:
    """Figs. 11–16: (a) desired vs tracked pose on the moving axis, (b) the tracking error of
    every axis, (c) the measured cable lengths, (d) the commanded tensions with the limits."""
    rows = res.tracking
    t = res.t[rows] - res.tracking_start_t
    s = _scale(axis)
    fig, axes = plt.subplots(2, 2, figsize=(13, 7.5))
    a, b, c, d = axes.ravel()
    a.plot(t, res.desired[rows, axis] * s, "r-", lw=1.6, label="desired")
    a.plot(t, res.truth[rows, axis] * s, "b-", lw=1.0, label="true (emulator)")
    a.plot(t, res.estimate[rows, axis] * s, "g--", lw=0.8, label="FK estimate")
    a.set(title=f"(a) {flagged(title, res)}", xlabel="time (s)", ylabel=AXIS_NAMES[axis])
    a.legend(fontsize=8)
    err = res.desired[rows] - res.truth[rows]
    for k in range(3):
        b.plot(t, err[:, k] * 1e3, lw=0.8, label=f"{'xyz'[k]} (mm)")
    for k in range(3, 6):
        b.plot(t, np.degrees(err[:, k]) * 10.0, lw=0.8, ls="--",
               label=f"{('rx', 'ry', 'rz')[k - 3]} (0.1°)")
    b.set(title="(b) tracking error, desired − true", xlabel="time (s)",
          ylabel="mm | 0.1°")
    b.legend(fontsize=7, ncol=2)
    for i in range(res.lengths.shape[1]):
        c.plot(t, res.lengths[rows, i], lw=0.9, label=f"L{i + 1}")
    c.set(title="(c) cable lengths (encoders)", xlabel="time (s)", ylabel="m")
    c.legend(fontsize=7, ncol=4)
    for i in range(res.tensions_cmd.shape[1]):
        d.plot(t, res.tensions_cmd[rows, i], lw=0.9, label=f"u{i + 1}")
    d.axhline(min(res.extra["tension_min"]), color="k", ls="--", lw=0.8)
    d.axhline(max(res.extra["tension_max"]), color="k", ls="--", lw=0.8)
    d.set(title="(d) commanded tensions (limits dashed)", xlabel="time (s)", ylabel="N")
    d.legend(fontsize=7, ncol=4)
    for x in axes.ravel():
        x.grid(alpha=0.3)
    return _save(fig, path)


def fk_convergence(rows: Sequence[dict], path: Path) -> Path:
    """Fig. 6: the pose error per LM iteration, the printed method beside the corrected one,
    one panel per Table 3 row."""
    n = len(rows)
    cols = 3
    fig, axes = plt.subplots(math.ceil(n / cols), cols, figsize=(13, 7), squeeze=False)
    styles = (("printed", "r", "as printed"), ("printed_eqs_5_7_fixed", "tab:orange",
                                                   "eqs. 5, 7 fixed"),
              ("corrected", "b", "corrected, cold start"),
              ("corrected_from_home", "tab:green", "corrected, from home"))
    for ax, row in zip(axes.ravel(), rows, strict=False):
        for key, colour, name in styles:
            if key not in row:
                continue
            p = np.maximum(row[key]["position_error_mm"], 1e-9)
            a = np.maximum(row[key]["angle_error_deg"], 1e-9)
            ax.semilogy(range(len(p)), p, ".-", color=colour, lw=1, ms=3,
                        label=f"{name}: position (mm)")
            ax.semilogy(range(len(a)), a, ":", color=colour, lw=1.2,
                        label=f"{name}: angle (°)")
        ax.set(title=row["row"], xlabel="LM iteration", ylabel="error (mm | °)")
        ax.grid(alpha=0.3, which="both")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes.ravel()[0].legend(fontsize=7)
    fig.suptitle("Fig. 6: FK error per iteration from the §2.4 initial estimate")
    return _save(fig, path)


def comparison_bars(table: Sequence[dict], path: Path) -> Path:
    """The feedback comparison: RMS position and angle error per trajectory and scheme,
    friction on (solid) and off (hatched)."""
    trajs = sorted({r["trajectory"] for r in table}, key=[r["trajectory"] for r in table].index)
    schemes = sorted({r["feedback"] for r in table}, key=[r["feedback"] for r in table].index)
    fig, axes = plt.subplots(1, 2, figsize=(14, 4.5))
    width = 0.8 / (2 * len(schemes))
    colours = {"fk": "tab:blue", "joint": "tab:orange", "oracle": "tab:green"}
    for ax, key, unit in ((axes[0], "rms_position_mm", "mm"), (axes[1], "rms_angle_deg", "°")):
        for j, scheme in enumerate(schemes):
            for f, friction in enumerate((True, False)):
                vals = []
                for tr in trajs:
                    hit = [r for r in table if r["trajectory"] == tr and r["feedback"] == scheme
                           and r["friction"] == friction]
                    v = hit[0][key] if hit else None
                    vals.append(np.nan if v is None else v)
                x = np.arange(len(trajs)) + (2 * j + f - len(schemes) + 0.5) * width
                ax.bar(x, vals, width, color=colours.get(scheme, "grey"),
                       hatch="" if friction else "//", edgecolor="k", lw=0.4,
                       label=f"{scheme}, friction {'on' if friction else 'off'}")
        ax.set_xticks(np.arange(len(trajs)), trajs)
        ax.set(ylabel=f"RMS error ({unit})", yscale="log")
        ax.grid(alpha=0.3, axis="y", which="both")
    axes[0].set_title("position (true pose vs desired)")
    axes[1].set_title("orientation")
    axes[1].legend(fontsize=7, ncol=3)
    cut = [f"{r['trajectory']}/{r['feedback']}" for r in table if r["exit"] == "aborted"]
    if cut:
        fig.suptitle(f"ABORTED (cut short by a signal): {', '.join(cut)}", color="red")
    return _save(fig, path)
