"""What the experiments share: one closed-loop case as a picklable spec run in a worker
process (lockstep against the in-process emulator), a process pool with a progress bar on
stderr, the step-response metrics of Figs. 9–10, and JSON output.

A case (`Case`) names its trajectory, gains (a preset plus per-field overrides), feedback
scheme, friction and safety overrides; `run_case` turns it into a `CaseResult` holding the
per-cycle arrays the figures need. The feedback schemes of the comparison:

* ``fk`` — the paper's: task-space SMC on the FK pose from the measured cable lengths;
* ``joint`` — joint-space PID on the cable lengths (controller/joint_space.py);
* ``oracle`` — the SMC on the emulator's true pose and pose rate (evaluation only: it is wired
  here, through `run_lockstep`'s ``configure`` hook, and no rig config can reach it).

Experiment runs shorten the start-up blend to `BLEND_S` (the platform starts at rest at the
home pose, a fraction of a millimetre from the trajectory's first pose), so the simulated
time goes to the motion itself.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from cdrpr.controller.control_config import GAIN_FIELDS
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.feasibility import check_trajectory
from cdrpr.controller.supervisor import State
from cdrpr.controller.trajectory import Trajectory, make_trajectory
from cdrpr.tools import interrupt, jsonout
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.errors import UsageError

BLEND_S = 0.5
FEEDBACKS = ("fk", "joint", "oracle")
STEP_BAND = 0.02          # settling band: ±2 % of the step
RISE_FROM, RISE_TO = 0.1, 0.9

T = TypeVar("T")
R = TypeVar("R")


@dataclass(frozen=True)
class Case:
    """One closed-loop run (picklable: sent to a worker process)."""

    label: str
    trajectory: str
    preset: str = "default"
    gains: tuple[tuple[str, tuple[float, ...]], ...] = ()   # (field, 6 values) overrides
    disturbance_estimate: bool | None = None
    feedback: str = "fk"
    friction: bool = True
    safety: tuple[tuple[str, float], ...] = ()
    duration_s: float | None = None      # None: the trajectory's own length
    config_path: str | None = None
    rrd: str | None = None
    seed: int | None = None


@dataclass
class CaseResult:
    """What a run leaves for the figures and tables (plain arrays, picklable)."""

    case: Case
    t: np.ndarray
    state: np.ndarray
    desired: np.ndarray
    estimate: np.ndarray
    truth: np.ndarray
    tensions_cmd: np.ndarray
    lengths: np.ndarray
    tracking_start_t: float
    step_time: float | None          # the trajectory's step (s after tracking start), if any
    exit: str
    events: list[dict[str, Any]]
    report: dict[str, Any]
    wall_s: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def tracking(self) -> np.ndarray:
        """Rows of the cycles in the TRACKING state."""
        return np.flatnonzero(self.state == State.TRACKING)


@functools.lru_cache(maxsize=4)
def base_config(path: str | None) -> Config:
    return load_config(path)


def case_config(case: Case) -> Config:
    """The config of ``case``: gains under the preset name ``experiment``, safety overrides,
    and with ``friction=False`` the emulated winches without viscous and Coulomb friction and
    the controller's winch model (its friction feed-forward, `robot.winch_friction`) without
    them too — the same controller, told the truth about a frictionless plant."""
    cfg = base_config(case.config_path)
    ctrl = cfg.control
    gains = ctrl.gains_for(case.preset, case.trajectory)
    if case.gains:
        unknown = [k for k, _ in case.gains if k not in GAIN_FIELDS]
        if unknown:
            raise ValueError(f"gains: unknown field(s) {unknown} (known: {GAIN_FIELDS})")
        gains = gains.replace(**{k: np.array(v, dtype=float) for k, v in case.gains})
    presets = dict(ctrl.presets)
    presets["experiment"] = gains
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(ctrl, presets=presets))
    if not case.friction:   # a frictionless winch, and a controller that knows it
        emu = cfg.emulator
        winch = dataclasses.replace(emu.winch, viscous_friction=0.0, coulomb_friction=0.0)
        cfg = dataclasses.replace(cfg, emulator=dataclasses.replace(emu, winch=winch))
        model = getattr(cfg.robot, "winch_friction", None)
        if model is not None:
            model = dataclasses.replace(model, viscous_friction=0.0, coulomb_friction=0.0)
            cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot,
                                                                     winch_friction=model))
    if case.safety:
        cfg = dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety,
                                                                  **dict(case.safety)))
    return cfg


def nominal_trajectory(cfg: Config, name: str) -> Trajectory:
    """The trajectory as the run will build it (from a start pose just off home)."""
    start = np.array(cfg.robot.home_pose, dtype=float)
    start[2] += 1e-4
    return make_trajectory(name, start, cfg.robot, blend_s=BLEND_S)


def _configure(cfg: Config, case: Case) -> Callable[[Any, Any], None]:
    """The hook run on the built loop: the short blend, then the feedback scheme."""
    dynamics = TaskSpaceDynamics(cfg.robot)

    def factory(start: np.ndarray) -> Trajectory:
        traj = make_trajectory(case.trajectory, start, cfg.robot, blend_s=BLEND_S)
        check_trajectory(traj, cfg.robot, dynamics)
        return traj

    def configure(loop: Any, emu: Any) -> None:
        loop.trajectory_factory = factory
        if case.feedback == "joint":
            from cdrpr.controller.joint_space import JointGains, JointSpaceController
            loop.tension_law = JointSpaceController(cfg.robot, JointGains(), loop.period,
                                                    loop.distributor)
        elif case.feedback == "oracle":
            loop.pose_source = _truth_source(emu)

    return configure


def _truth_source(emu: Any) -> Callable[[int], tuple[np.ndarray, np.ndarray] | None]:
    """The emulator's true pose and Euler-angle rates at the sensor sample of cycle k (the
    truth row is appended just after the sensor frames go out: wait for it briefly)."""

    def source(k: int) -> tuple[np.ndarray, np.ndarray] | None:
        deadline = time.perf_counter() + 1.0
        while True:
            try:
                truth = emu.truth_at(k).truth
                return truth.pose, truth.pose_rate
            except KeyError:
                if time.perf_counter() > deadline:
                    return None
                time.sleep(0)

    return source


def run_case(case: Case) -> CaseResult:
    """Run ``case`` (in this process) and keep what the experiments need."""
    from cdrpr.tools.service import ControllerChoice
    from cdrpr.tools.session import make_report, run_lockstep

    if case.feedback not in FEEDBACKS:
        raise ValueError(f"feedback: unknown {case.feedback!r} (known: {', '.join(FEEDBACKS)})")
    signum = interrupt.requested()
    if signum is not None:   # a worker given a case after the signal: not run
        raise interrupt.Interrupted(signum)
    cfg = case_config(case)
    duration = case.duration_s
    if duration is None:
        duration = nominal_trajectory(cfg, case.trajectory).duration
    choice = ControllerChoice(case.trajectory, "experiment",
                              disturbance_estimate=case.disturbance_estimate)
    sinks = None
    if case.rrd is not None:
        from cdrpr.tools.telemetry_sinks import TelemetrySinks
        sinks = TelemetrySinks(save=Path(case.rrd))
    t0 = time.perf_counter()
    with interrupt.reports_aborted_runs():   # Ctrl-C: this run's aborted result, flagged
        result = run_lockstep(cfg, choice, duration, seed=case.seed, sinks=sinks,
                              configure=_configure(cfg, case))
    wall = time.perf_counter() - t0
    loop = result.loop
    rec = loop.record
    n = rec.cycles
    report = make_report(cfg, result, trajectory=case.trajectory, duration_s=duration,
                         rate_hz=1.0 / loop.period)
    traj = loop.trajectory
    step = getattr(traj, "step_time", None) if traj is not None else None
    truth = result.truth if result.truth is not None else np.full((n, 6), np.nan)
    return CaseResult(
        case=case, t=rec.t[:n].copy(), state=rec.state[:n].copy(),
        desired=rec.desired[:n].copy(), estimate=rec.estimate[:n].copy(),
        truth=truth[:n].copy(), tensions_cmd=rec.tensions_cmd[:n].copy(),
        lengths=rec.lengths[:n].copy(), tracking_start_t=float(rec.tracking_start_t),
        step_time=float(step) if step is not None else None, exit=result.outcome.value,
        events=[e.to_dict() for e in loop.supervisor.events], report=report, wall_s=wall,
        extra={"tension_min": np.array(cfg.robot.tension_min).tolist(),
               "tension_max": np.array(cfg.robot.tension_max).tolist(),
               "duration_s": duration,
               "gains": cfg.control.gains_for("experiment").as_dict()})


# -- parallel runs with a progress bar ----------------------------------------------------

class Progress:
    """A one-line progress bar on stderr: ``name [#####.....] 3/6 label 12.3 s``."""

    def __init__(self, name: str, total: int, stream: Any = None, width: int = 24) -> None:
        self.name, self.total, self.width = name, total, width
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.t0 = time.perf_counter()
        self._draw("")

    def _draw(self, label: str) -> None:
        filled = self.width * self.done // max(self.total, 1)
        bar = "#" * filled + "." * (self.width - filled)
        elapsed = time.perf_counter() - self.t0
        end = "\n" if self.done >= self.total else ""
        self.stream.write(f"\r{self.name} [{bar}] {self.done}/{self.total} "
                          f"{label[:28]:<28} {elapsed:6.1f} s{end}")
        self.stream.flush()

    def step(self, label: str) -> None:
        self.done += 1
        self._draw(label)


def parallel_map(fn: Callable[[T], R], items: Sequence[T], *, jobs: int, name: str,
                 label: Callable[[T], str] = str) -> list[R | None]:
    """``[fn(x) for x in items]`` over ``jobs`` processes (in order), with a progress bar.
    ``jobs <= 1`` or a single item runs in this process.

    On SIGINT/SIGTERM (tools/interrupt.py) nothing new starts: running runs stop in a
    controlled way and return their aborted results, the items not run are None, and
    `interrupt.requested()` tells the caller."""
    progress = Progress(name, len(items))
    results: list[Any] = [None] * len(items)
    if jobs <= 1 or len(items) <= 1:
        with contextlib.suppress(interrupt.Interrupted):   # stop where the signal came
            for i, item in enumerate(items):
                results[i] = fn(item)
                progress.step(label(item))
                if interrupt.requested() is not None:
                    break
        return results
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(items)), initializer=_worker_signals)
    futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
    try:
        for fut in as_completed(futures):
            i = futures[fut]
            results[i] = fut.result()
            progress.step(label(items[i]))
    except interrupt.Interrupted as exc:
        for proc in list(getattr(pool, "_processes", {}).values()):   # a signal sent to this
            with contextlib.suppress(ProcessLookupError):             # process only: pass it on
                os.kill(proc.pid, exc.signum)
        pool.shutdown(wait=True, cancel_futures=True)
        for fut, i in futures.items():
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                results[i] = fut.result()
        return results
    pool.shutdown(wait=True)
    return results


def _worker_signals() -> None:
    """In a worker: a signal outside a run is noted (the next run stops at once), never a
    traceback; inside a run the loop stops in a controlled way (session.stop_on_signals)."""
    for s in interrupt.SIGNALS:
        signal.signal(s, lambda signum, frame: interrupt.note(signum))


@dataclass
class Plan:
    """An experiment's closed-loop runs and what it makes of their results (figures, JSON):
    plans are run together so that one process pool stays busy across experiments."""

    name: str
    cases: list[Case]
    finish: Callable[[list[CaseResult]], dict[str, Any]]
    json_path: Path | None = None   # where finish writes its JSON (an interrupted plan's too)


def run_plans(plans: Sequence[Plan], *, jobs: int) -> list[dict[str, Any]]:
    """Every plan's cases in one pool — longest first, identical cases (the same run under
    two labels, e.g. Fig. 10's base case is Fig. 9's c3 = 25) once — then each plan's
    ``finish`` on its own results, in order."""
    keys: dict[Case, int] = {}
    unique: list[Case] = []
    index: list[list[int]] = []
    for plan in plans:
        rows = []
        for case in plan.cases:
            key = dataclasses.replace(case, label="")
            if key not in keys:
                keys[key] = len(unique)
                unique.append(case)
            rows.append(keys[key])
        index.append(rows)
    order = sorted(range(len(unique)), key=lambda i: -_cost(unique[i]))
    name = plans[0].name if len(plans) == 1 else "experiments"
    done = parallel_map(run_case, [unique[i] for i in order], jobs=jobs, name=name,
                        label=lambda c: c.label)
    results: list[CaseResult | None] = [None] * len(unique)
    for i, res in zip(order, done, strict=True):
        results[i] = res
    docs = []
    for plan, rows in zip(plans, index, strict=True):
        got = [results[i] for i in rows]
        if any(r is None for r in got):   # interrupted before every run of it had finished
            docs.append(_unfinished(plan, got))
            continue
        mine = [dataclasses.replace(r, case=case)
                for r, case in zip(got, plan.cases, strict=True) if r is not None]
        docs.append(plan.finish(mine))
    return docs




def _unfinished(plan: Plan, got: list[CaseResult | None]) -> dict[str, Any]:
    """The document of an experiment interrupted before all its runs finished: no figure,
    which runs finished and how; written where its JSON goes."""
    signum = interrupt.requested()
    runs = [{"label": c.label, "exit": r.exit if r is not None else "not run"}
            for c, r in zip(plan.cases, got, strict=True)]
    doc: dict[str, Any] = {
        "experiment": plan.name, "aborted": True,
        "interrupted_by": interrupt.name(signum) if signum is not None else None,
        "runs": runs,
        "aborted_runs": [r["label"] for r in runs if r["exit"] != "completed"],
    }
    if plan.json_path is not None:
        doc["files"] = [str(write_json(plan.json_path, doc))]
    return doc


def _cost(case: Case) -> float:
    """Simulated seconds of a case (for scheduling the longest first)."""
    if case.duration_s is not None:
        return case.duration_s
    return nominal_trajectory(base_config(case.config_path), case.trajectory).duration


# -- step-response metrics (Figs. 9–10) ----------------------------------------------------

def step_metrics(res: CaseResult, axis: int = 2) -> dict[str, Any]:
    """Rise time (10 → 90 %), overshoot (% of the step), settling time (last exit from the
    ±2 % band) and RMS position error of the true pose, all from the step on; times in s
    after the step (``step_time`` + tracking start)."""
    if res.step_time is None or not math.isfinite(res.tracking_start_t):
        raise ValueError(f"{res.case.label}: not a step run (no step time / no tracking)")
    t_step = res.tracking_start_t + res.step_time
    rows = res.tracking
    rows = rows[res.t[rows] >= t_step - 1e-9]
    if rows.size < 2:
        raise ValueError(f"{res.case.label}: the run stopped before the step "
                         f"({res.exit}: {res.events[-1]['detail'] if res.events else ''})")
    t = res.t[rows] - t_step
    y = res.truth[rows, axis]
    y0 = float(res.truth[rows[0], axis])
    target = float(res.desired[rows[-1], axis])
    step = target - y0
    frac = (y - y0) / step
    rise = _crossing(t, frac, RISE_TO) - _crossing(t, frac, RISE_FROM)
    overshoot = max(0.0, float(np.max(frac)) - 1.0) * 100.0
    outside = np.flatnonzero(np.abs(frac - 1.0) > STEP_BAND)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == frac.size - 1:
        settling = math.nan            # never settled within the run
    else:
        settling = float(t[outside[-1] + 1])
    err = res.desired[rows, :3] - res.truth[rows, :3]
    rms = float(np.sqrt(np.mean(np.sum(err * err, axis=1)))) * 1e3
    final = float(np.mean(y[t >= t[-1] - 1.0]))
    return {"rise_time_s": _num(rise), "overshoot_pct": overshoot,
            "settling_time_s": _num(settling), "rms_position_mm": rms,
            "steady_state_error_mm": (target - final) * 1e3, "step_m": step,
            "exit": res.exit}


def _crossing(t: np.ndarray, frac: np.ndarray, level: float) -> float:
    """First time ``frac`` reaches ``level`` (linear interpolation), NaN if never."""
    idx = np.flatnonzero(frac >= level)
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    f0, f1 = frac[i - 1], frac[i]
    return float(t[i - 1] + (level - f0) / (f1 - f0) * (t[i] - t[i - 1]))


def _num(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


# -- output ---------------------------------------------------------------------------

def out_dir(base: Path, name: str) -> Path:
    d = base / name
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out: cannot create {d}: {exc.strerror}") from None
    return d


def write_json(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(jsonout.dumps(doc) + "\n")
    return path


def write_results_json(path: Path, doc: dict[str, Any], results: Iterable[CaseResult]) -> Path:
    """A finished experiment's JSON: ``doc`` with ``aborted_runs`` added last, the labels of
    the runs stopped by a signal (their figures and exits flag them too)."""
    doc["aborted_runs"] = [r.case.label for r in results if r.exit == "aborted"]
    return write_json(path, doc)
