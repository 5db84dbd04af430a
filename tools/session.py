"""One run of the controller service, as a library call: what `cdrpr run`, the experiments,
the benchmarks and the tests share.

`run_lockstep` runs the controller against the in-process emulator on python-can's virtual
bus in lockstep (deterministic, as fast as the machine goes); `make_report` turns any run
into the report of `cdrpr run --report`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import can
import numpy as np
from cdrpr.controller.loop import STAGES, ControlLoop
from cdrpr.controller.realtime import set_fifo_all
from cdrpr.controller.supervisor import STATE_NAMES, Outcome
from cdrpr.drivers.recording import BusRecorder, RecordingError
from cdrpr.drivers.virtual import FastVirtualBus
from cdrpr.sim.barrier import LockstepBarrierBus
from cdrpr.tools import interrupt
from cdrpr.tools import report as reports
from cdrpr.tools.config_loader import Config
from cdrpr.tools.cpu_meter import CpuMeter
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
    """SIGINT/SIGTERM → a controlled shutdown of the loop (not an exception mid-cycle); once
    it has stopped, `interrupt.after_loop` decides whether the command goes on to report the
    aborted run or stops (tools/interrupt.py)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum: int, frame: FrameType | None) -> None:
        interrupt.note(signum)
        loop.request_stop(f"signal {signal.Signals(signum).name}")

    old = {s: signal.signal(s, on_signal) for s in interrupt.SIGNALS}
    noted = interrupt.requested()
    if noted is not None:   # the signal came while the run was being set up
        loop.request_stop(f"signal {interrupt.name(noted)}")
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    interrupt.after_loop()


def recorded(bus: can.BusABC, path: str | None, clock: Callable[[], float] | None = None
             ) -> tuple[Any, BusRecorder | None]:
    """``bus`` wrapped to record every frame to ``path`` (None: no recording); ``clock``:
    every frame stamped by it (a lockstep run's emulator time) instead of the wall clock."""
    if path is None:
        return bus, None
    try:
        recorder = BusRecorder(path, clock=clock, restamp=clock is not None)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    return RecordedBus(bus, recorder), recorder


def align_truth(loop: ControlLoop, arrays: dict[str, np.ndarray]) -> np.ndarray:
    """True poses per recorded cycle (NaN where the emulator has none)."""
    n = loop.record.cycles
    out = np.full((n, 6), np.nan)
    cycles = arrays["cycle"]
    if cycles.size == 0 or n == 0:
        return out
    # the record's cycle numbers increase but skip cycles after a stall: match them up
    rows = loop.record.cycle[:n]
    j = np.searchsorted(rows, cycles)
    ok = (cycles >= 0) & (j < n)
    ok[ok] = rows[j[ok]] == cycles[ok]
    out[j[ok]] = arrays["pose"][ok]
    return out


def run_lockstep(cfg: Config, choice: ControllerChoice, duration_s: float, *,
                 faults: Sequence[Any] = (), seed: int | None = None,
                 sinks: Any = None, can_log: str | None = None,
                 live_truth: bool = True,
                 configure: Callable[[ControlLoop, Any], None] | None = None) -> RunResult:
    """The controller against the in-process emulator, lockstep on a private virtual bus.

    ``configure(loop, emulator)``, when given, is called on the built loop before the run
    starts (experiments use it to plug in a tension law or an evaluation-only pose source)."""
    from cdrpr.sim.emulator import Emulator

    rate = choice.rate_hz or cfg.loop.rate_hz
    channel = f"cdrpr-lockstep-{os.getpid()}-{time.monotonic_ns()}"
    ctrl_bus = FastVirtualBus(channel=channel)
    emu_bus = FastVirtualBus(channel=channel)
    kwargs: dict[str, Any] = {"faults": tuple(cfg.emulator_run.faults) + tuple(faults)}
    if seed is not None:
        kwargs["seed"] = seed
    try:
        emu = Emulator.from_config(cfg, emu_bus, rate_hz=rate, lockstep=True, **kwargs)
        bus, recorder = recorded(ctrl_bus, can_log, clock=emu.log_clock)
        try:
            with telemetry(cfg, sinks, rate) as tel:
                def truth(k: int) -> np.ndarray | None:
                    try:
                        return emu.truth_at(k).truth.pose
                    except KeyError:
                        return None

                loop = build_loop(cfg, bus, choice=choice, lockstep=True,
                                  duration_s=duration_s, telemetry=tel,
                                  truth=truth if (tel is not None and live_truth) else None)
                # exact lockstep receive: a frame missing when the emulator answered SYNC k
                # is missing from cycle k (no per-cycle timeout; sim/barrier.py)
                hw = loop.hardware
                hw.bus = LockstepBarrierBus(hw.bus, emu)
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


@dataclass
class EmulatorProcess:
    """`cdrpr emulate` in its own process on a loopback bridge (see `emulator_process`)."""

    bridge: Any
    proc: subprocess.Popen[str]
    truth_log: Path
    ready: dict[str, Any]

    def connect(self) -> can.BusABC:
        """A controller-side bus on the bridge."""
        return self.bridge.connect()

    def finish(self, timeout: float = 20.0) -> dict[str, Any] | None:
        """Stop the emulator (SIGTERM: it closes its logs) and return its "done" line."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return _last_event(out, "done")


#: How the controller reaches the emulator process: "serve" (the default) — the emulator is
#: the bus server itself (`cdrpr emulate --serve`, sim/relay.py's RelayBus): one process and
#: one TCP hop fewer; "relay" — a bridge process between them (sim/relay.py). Measured in one
#: `cdrpr bench loop` each (docs/emulator.md): serve no bridge's CPU (relay: 0.08 of a core)
#: and SYNC → last sensor frame p99 0.76 ms against 1.14 ms.
TRANSPORTS = ("serve", "relay")
DEFAULT_TRANSPORT = "serve"


class _Served:
    """The emulator's own server as the bridge (``transport="serve"``)."""

    pid = None

    def __init__(self, url: str) -> None:
        self.url = url

    def connect(self) -> can.BusABC:
        from cdrpr.sim.bridge import connect_remote

        return connect_remote(self.url)

    def stop(self) -> None:
        pass


@contextlib.contextmanager
def emulator_process(cfg: Config, *, rate_hz: float, config_path: str | Path | None = None,
                     faults: Sequence[Any] = (), seed: int | None = None,
                     ready_timeout_s: float = 30.0,
                     transport: str = DEFAULT_TRANSPORT) -> Iterator[EmulatorProcess]:
    """Start `cdrpr emulate` (wall clock) on a loopback bridge on 127.0.0.1 — a relay
    process, or the emulator's own server with ``transport="serve"`` — and wait until it is
    ready; on exit stop both, whatever happened."""
    from cdrpr.sim.bridge import Bridge, BridgeError

    if transport not in TRANSPORTS:
        raise ValueError(f"transport: must be one of {', '.join(TRANSPORTS)}, "
                         f"got {transport!r}")
    tmp = Path(tempfile.mkdtemp(prefix="cdrpr-run-"))
    bridge: Any = None
    if transport == "relay":
        try:
            bridge = Bridge().start()
        except BridgeError as exc:
            raise UsageError(f"cannot start the loopback bridge: {exc}") from None
    proc: subprocess.Popen[str] | None = None
    try:
        truth_log = tmp / "truth.npz"
        cmd = [sys.executable, "-m", "cdrpr.tools.cli", "emulate"]
        cmd += (["--interface", "remote", "--channel", bridge.url] if bridge is not None
                else ["--serve"])
        cmd += ["--truth-log", str(truth_log), "--rate", repr(rate_hz)]
        if config_path is not None:
            cmd += ["--config", str(config_path)]
        if seed is not None:
            cmd += ["--seed", str(seed)]
        for f in faults:
            cmd += ["--fault", str(f)]
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=single_threaded_blas())
        ready = _wait_ready(proc, ready_timeout_s)
        if bridge is None:
            bridge = _Served(str(ready["bridge_url"]))
        # The emulator's physics thread and the bridge are on the data path: the same
        # real-time class as the loop (controller/realtime.py), when allowed — every thread
        # of both processes, not only their main threads.
        for pid in (proc.pid, bridge.pid):
            if pid is not None:
                set_fifo_all(cfg.loop.realtime_priority, pid)
        yield EmulatorProcess(bridge, proc, truth_log, ready)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        if bridge is not None:
            bridge.stop()
        for f in tmp.iterdir():
            f.unlink()
        tmp.rmdir()


def single_threaded_blas() -> dict[str, str]:
    """The environment for a child on the data path: one BLAS thread. OpenBLAS otherwise
    starts a worker per core that spins after each threaded call; under SCHED_FIFO
    (`set_fifo_all`) a spinning worker holds a core (measured: 25 deadline misses in 10 s and
    a safe stop), and its matrices (at most 8×6 on the loop, 30×30 in the plant) gain nothing
    from a second thread on a 2-core machine shared by three processes."""
    env = dict(os.environ)
    for key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(key, "1")
    return env


def _wait_ready(proc: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            err = proc.stderr.read() if proc.stderr else ""
            last = err.strip().splitlines()[-1] if err.strip() else "no output"
            raise UsageError(f"the emulator process ended before it was ready: {last}")
        with contextlib.suppress(json.JSONDecodeError):
            event = json.loads(line)
            if isinstance(event, dict) and event.get("event") == "ready":
                return event
    raise UsageError(f"the emulator process was not ready within {timeout:g} s")


def _last_event(out: str, name: str) -> dict[str, Any] | None:
    found = None
    for line in out.splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            event = json.loads(line)
            if isinstance(event, dict) and event.get("event") == name:
                found = event
    return found


def run_wall_emulated(cfg: Config, choice: ControllerChoice, duration_s: float, *,
                      config_path: str | Path | None = None, faults: Sequence[Any] = (),
                      seed: int | None = None, sinks: Any = None, can_log: str | None = None,
                      transport: str = DEFAULT_TRANSPORT) -> RunResult:
    """The controller on the wall clock against the emulator in its own process over the
    loopback bridge (``transport``: see `TRANSPORTS`): real timing, real transport."""
    from cdrpr.sim.emulator import read_truth_log

    rate = choice.rate_hz or cfg.loop.rate_hz
    with emulator_process(cfg, rate_hz=rate, config_path=config_path, faults=faults,
                          seed=seed, transport=transport) as emu:
        ctrl_bus = emu.connect()
        bus, recorder = recorded(ctrl_bus, can_log)
        try:
            with telemetry(cfg, sinks, rate) as tel:
                loop = build_loop(cfg, bus, choice=choice, lockstep=False,
                                  duration_s=duration_s, telemetry=tel)
                # the CPU share of each process over the controller phase (the loop's run)
                cpu = CpuMeter({"controller": None, "emulator": emu.proc.pid,
                                "bridge": emu.bridge.pid if emu.bridge.pid is not None
                                else -1})
                cpu.start()
                try:
                    with stop_on_signals(loop):
                        loop.run()
                finally:
                    cpu.stop()
        finally:
            if recorder is not None:
                recorder.stop()
            ctrl_bus.shutdown()
        done = emu.finish()
        arrays = read_truth_log(emu.truth_log) if emu.truth_log.exists() else None
    truth = align_truth(loop, arrays) if arrays is not None else None
    lateness = done.get("wake_lateness") if done is not None else None
    return RunResult(loop, truth, "wall_clock",
                     {"emulator": {"ready": emu.ready, "done": done,
                                   "wake_lateness": lateness},
                      "cpu": cpu.shares()}, arrays)


def timing_summary(loop: ControlLoop) -> dict[str, Any]:
    """The report's ``timing`` object: compute, jitter, misses, stalls, per-stage breakdown."""
    timer = loop.timer
    return {
        "compute_us": timer.compute().to_dict(),
        "period_jitter_us": timer.jitter().to_dict(),
        "deadline_misses": timer.deadline_misses,
        # wall clock: wake-ups more than a period late, the cycles they skipped, the latest
        "stalls": timer.stalls,
        "overruns": timer.overruns,           # cycles whose own work took longer than a period
        "skipped_cycles": timer.skipped_cycles,
        "longest_stall_ms": round(timer.longest_stall_us * 1e-3, 3),
        # SYNC sent → the cycle's 16th sensor frame in, over the complete cycles
        "sync_to_last_frame_us": timer.sync_to_last_frame().to_dict(),
        "breakdown_us": {name: p.to_dict() for name, p in timer.breakdown().items()
                         if name in STAGES},
    }


def make_report(cfg: Config, result: RunResult, *, trajectory: str, duration_s: float,
                rate_hz: float) -> dict[str, Any]:
    """The run report (`tools/report.py`) of ``result``."""
    loop = result.loop
    sup = loop.supervisor
    snap = loop.hardware.snapshot
    extra: dict[str, Any] = {"mode": result.mode, "frames": snap.stats.to_dict(),
                             "bus": snap.bus_health.to_dict(),
                             "devices": reports.devices_summary(loop.record, snap.heartbeat_nodes,
                                                                loop.hardware.node_names),
                             **result.extra}
    if sup.fault is not None:
        extra["reason"] = f"{sup.fault.kind}: {sup.fault.detail}"
    return reports.build_report(
        record=loop.record, truth=result.truth, trajectory=trajectory, duration_s=duration_s,
        rate_hz=rate_hz, settling_s=cfg.loop.settling_s, tension_min=cfg.robot.tension_min,
        tension_max=cfg.robot.tension_max, timing=timing_summary(loop),
        events=[e.to_dict() for e in sup.events], exit=result.outcome.value, extra=extra)
