"""One run of the controller service, as a library call: what `cdrpr run`, the experiments,
the benchmarks and the tests share.

`run_lockstep` runs the controller against the in-process emulator on python-can's virtual
bus in lockstep (deterministic, as fast as the machine goes); `make_report` turns any run
into the report of `cdrpr run --report`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

import can
import numpy as np
from cdrpr.controller.loop import STAGES, ControlLoop
from cdrpr.controller.supervisor import STATE_NAMES, Outcome
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.recording import BusRecorder, RecordingError
from cdrpr.drivers.virtual import FastVirtualBus
from cdrpr.tools import report as reports
from cdrpr.tools.config_loader import Config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.service import ControllerChoice, RecordedBus, build_loop


@dataclass
class RunResult:
    """What a run leaves behind: the loop (record, timer, supervisor, receiver), the true
    poses aligned with the record's cycles (None on a rig), and mode-specific extras."""

    loop: ControlLoop
    truth: np.ndarray | None
    mode: str
    extra: dict[str, Any] = field(default_factory=dict)
    truth_arrays: dict[str, np.ndarray] | None = None

    @property
    def outcome(self) -> Outcome:
        return self.loop.supervisor.outcome or Outcome.ABORTED


@contextlib.contextmanager
def telemetry(cfg: Config, sinks: Any, rate: float) -> Iterator[Any]:
    """A `Telemetry` on ``sinks`` (None: no telemetry), closed (files complete) on exit."""
    if sinks is None:
        yield None
        return
    from cdrpr.controller.telemetry import Telemetry, TelemetryError

    try:
        tel = Telemetry(cfg.robot, sinks, rate_hz=rate)
    except TelemetryError as exc:
        raise UsageError(str(exc)) from None
    tel.set_state_names(STATE_NAMES)
    try:
        yield tel
    finally:
        tel.close()


@contextlib.contextmanager
def stop_on_signals(loop: ControlLoop) -> Iterator[None]:
    """SIGINT/SIGTERM → a controlled shutdown of the loop (not an exception mid-cycle)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: FrameType | None) -> None:
        loop.request_stop(f"signal {signal.Signals(signum).name}")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def recorded(bus: can.BusABC, path: str | None) -> tuple[Any, BusRecorder | None]:
    """``bus`` wrapped to record every frame to ``path`` (None: no recording)."""
    if path is None:
        return bus, None
    try:
        recorder = BusRecorder(path)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    return RecordedBus(bus, recorder), recorder


def align_truth(loop: ControlLoop, arrays: dict[str, np.ndarray]) -> np.ndarray:
    """True poses per recorded cycle (NaN where the emulator has none)."""
    n = loop.record.cycles
    out = np.full((n, 6), np.nan)
    cycles = arrays["cycle"]
    if cycles.size == 0:
        return out
    ok = (cycles >= 0) & (cycles < n)
    out[cycles[ok]] = arrays["pose"][ok]
    return out


def run_lockstep(cfg: Config, choice: ControllerChoice, duration_s: float, *,
                 faults: Sequence[Any] = (), seed: int | None = None,
                 sinks: Any = None, can_log: str | None = None,
                 frame_map: FrameMap | None = None,
                 live_truth: bool = True,
                 configure: Callable[[ControlLoop, Any], None] | None = None) -> RunResult:
    """The controller against the in-process emulator, lockstep on a private virtual bus.

    ``configure(loop, emulator)``, when given, is called on the built loop before the run
    starts (experiments use it to plug in a tension law or an evaluation-only pose source)."""
    from cdrpr.sim.emulator import Emulator

    fm = frame_map if frame_map is not None else FrameMap.load(cfg.can.dbc)
    rate = choice.rate_hz or cfg.loop.rate_hz
    channel = f"cdrpr-lockstep-{os.getpid()}-{time.monotonic_ns()}"
    ctrl_bus = FastVirtualBus(channel=channel)
    emu_bus = FastVirtualBus(channel=channel)
    kwargs: dict[str, Any] = {"faults": tuple(cfg.emulator_run.faults) + tuple(faults),
                              "frame_map": fm}
    if seed is not None:
        kwargs["seed"] = seed
    try:
        emu = Emulator.from_config(cfg, emu_bus, rate_hz=rate, lockstep=True, **kwargs)
        bus, recorder = recorded(ctrl_bus, can_log)
        try:
            with telemetry(cfg, sinks, rate) as tel:
                def truth(k: int) -> np.ndarray | None:
                    try:
                        return emu.truth_at(k).truth.pose
                    except KeyError:
                        return None

                loop = build_loop(cfg, bus, choice=choice, lockstep=True,
                                  duration_s=duration_s, telemetry=tel,
                                  truth=truth if (tel is not None and live_truth) else None,
                                  frame_map=fm)
                if configure is not None:
                    configure(loop, emu)
                emu.start()
                try:
                    with stop_on_signals(loop):
                        loop.run()
                finally:
                    emu.stop()
        finally:
            if recorder is not None:
                recorder.stop()
        arrays = emu.truth_arrays()
    finally:
        ctrl_bus.shutdown()
        emu_bus.shutdown()
    extra = {"emulator": {"syncs": emu.stats.syncs, "devices": emu.devices.stats}}
    return RunResult(loop, align_truth(loop, arrays), "lockstep", extra, arrays)


def timing_summary(loop: ControlLoop) -> dict[str, Any]:
    """The report's ``timing`` object: compute, jitter, misses, per-stage breakdown."""
    timer = loop.timer
    return {
        "compute_us": timer.compute().to_dict(),
        "period_jitter_us": timer.jitter().to_dict(),
        "deadline_misses": timer.deadline_misses,
        "breakdown_us": {name: p.to_dict() for name, p in timer.breakdown().items()
                         if name in STAGES},
    }


def make_report(cfg: Config, result: RunResult, *, trajectory: str, duration_s: float,
                rate_hz: float) -> dict[str, Any]:
    """The run report (`tools/report.py`) of ``result``."""
    loop = result.loop
    sup = loop.supervisor
    extra: dict[str, Any] = {"mode": result.mode, "frames": loop.receiver.stats.to_dict(),
                             **result.extra}
    if sup.fault is not None:
        extra["reason"] = f"{sup.fault.kind}: {sup.fault.detail}"
    return reports.build_report(
        record=loop.record, truth=result.truth, trajectory=trajectory, duration_s=duration_s,
        rate_hz=rate_hz, settling_s=cfg.loop.settling_s, tension_min=cfg.robot.tension_min,
        tension_max=cfg.robot.tension_max, timing=timing_summary(loop),
        events=[e.to_dict() for e in sup.events], exit=result.outcome.value, extra=extra)
