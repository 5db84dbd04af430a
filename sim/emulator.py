"""The emulator runner: the plant and its CAN devices behind one bus, one run loop over a clock.

The loop (`_run_loop`) waits for a frame, lets the clock (sim/emulator_clock.py) move the
physics to it, hands it to the CANopen side (`sim.canopen_slave`: NMT, SDO requests, enabled
RPDOs — the place where commands arrive; node ids from the ``canopen:`` section, any m; any
other frame is counted, ``ignored_frames``, and dropped) and answers a SYNC (`_answer`). On
SYNC k the emulator

1. lets the clock advance the physics: lockstep (``lockstep=True``, the mode tests use)
   applies the drive commands received so far (their CiA 402 transitions happened on
   arrival; the torques and power stages reach the plant now) and advances exactly one
   control period (``physics_rate / rate`` RK4 steps, an integer) — except on the very first
   SYNC, which starts the emulator's time at 0; the wall clock (``lockstep=False``) has run
   every step due by the SYNC's arrival, step j at ``t0 + j · physics_dt``;
2. hands out latched fault events due by then (cable-break, drive-fault), checks the
   drives' command timeouts, queues the EMCY / heartbeat frames due;
3. samples the encoders and tension sensors and sends the nodes' TPDOs of SYNC k after every
   other queued frame (SDO answers go out at once, in lockstep too);
4. records the ground truth of that instant (`truth_at`; sim/truth.py).

A delay fault's TPDOs of SYNC k go out with the first RPDO taken after the answer (the
master commands once its window closed): after the window, before SYNC k+1, as a slow
node's; with no command, before SYNC k+1's answer. `late_pending` / `wait_late` let the
lockstep barrier (sim/barrier.py) wait for them before the controller's next drain.

Nothing in lockstep reads a clock (only the idle heartbeats before the first SYNC do, and
they touch no state), so two runs with the same inputs are bit-identical at any load. On the
wall clock the loop is event-driven (200 wake-ups a second plus the frames, not one per
physics step) and records its own wake-up lateness (`sim.lateness`).

Runs in-process as a thread (`Emulator.start` / `stop`, a context manager) on any python-can
bus — the virtual bus in tests, the loopback bridge (`sim.bridge`) between processes, a real
adapter — or in the calling thread (`run`, used by ``cdrpr emulate``). Ground truth never
goes on the bus: `truth_at(cycle)` / `truth_arrays()` in-process and a truth log file
(``.npz`` or ``.jsonl``, sim/truth_log.py) in process mode.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import numpy as np
from cdrpr.config.robot import RobotConfig
from cdrpr.drivers.canopen_config import CanopenConfig, canopen_config_of
from cdrpr.drivers.remote_wire import (
    BINARY_MSG,
    DATA_AT,
    IS_ERR,
    IS_EXT,
    IS_RTR,
    message_of_payload,
)
from cdrpr.sim.canopen_slave import SlaveNetwork
from cdrpr.sim.config import EmulatorConfig, steps_per_cycle
from cdrpr.sim.devices import Devices, DeviceTiming
from cdrpr.sim.emulator_clock import POLL_S, EmulatorClock, LockstepClock, WallClock
from cdrpr.sim.emulator_io import BusIO, EmulatorStats
from cdrpr.sim.faults import FaultSchedule, FaultSpec, check_devices
from cdrpr.sim.lateness import WakeLateness
from cdrpr.sim.plant import Plant
from cdrpr.sim.run_config import DEFAULT_COMMAND_TIMEOUT_CYCLES
from cdrpr.sim.truth import (
    TruthRecord,
    TruthStore,
    record_from_row,
    split_rows,
    truth_row,
    truth_width,
)
from cdrpr.sim.truth_log import TruthLogWriter
from cdrpr.sim.truth_log import read_truth_log as read_truth_log  # the process mode's reader

DEFAULT_RATE_HZ = 200.0
_COST_RING = 1 << 16             # per-period physics costs kept for statistics

class Emulator:
    """The emulated prototype on a python-can bus (see the module docstring)."""

    def __init__(self, robot: RobotConfig, config: EmulatorConfig, bus: can.BusABC, *,
                 rate_hz: float = DEFAULT_RATE_HZ, lockstep: bool = True,
                 faults: Sequence[FaultSpec] = (),
                 command_timeout_cycles: int = DEFAULT_COMMAND_TIMEOUT_CYCLES,
                 seed: int = 0,
                 can_log: str | Path | None = None, truth_log: str | Path | None = None,
                 keep_truth: bool = True, canopen: CanopenConfig | None = None) -> None:
        self.robot = robot
        self.config = config
        self.bus = bus
        self.rate_hz = float(rate_hz)
        self.lockstep = lockstep
        self.clock: EmulatorClock = LockstepClock(self) if lockstep else WallClock(self)
        self.steps_per_cycle = steps_per_cycle(config.physics_rate_hz, self.rate_hz)
        self.faults = tuple(faults)
        check_devices(self.faults, robot.n_cables)
        co = canopen if canopen is not None else canopen_config_of({})
        if len(co.roles["drive"].nodes) != robot.n_cables:
            raise ValueError(f"canopen.devices.drive.nodes: {len(co.roles['drive'].nodes)} "
                             f"nodes for a robot with {robot.n_cables} cables")
        self.plant = Plant(robot, config, seed=seed)
        self.timing = DeviceTiming.of(self.steps_per_cycle, command_timeout_cycles)
        self.devices = Devices(co.roles["drive"].nodes, self.timing, robot.metres_per_count)
        self.schedule = FaultSchedule(self.faults, self.rate_hz)
        self.slaves = self._slave_network(co)
        self.stats = EmulatorStats()
        self.error: BaseException | None = None
        self.period_costs_ns = np.zeros(_COST_RING, dtype=np.int64)
        #: wall clock: the lateness of each wake-up that found physics due (sim/lateness.py)
        self.lateness = WakeLateness(round(1e9 / self.rate_hz))
        self._keep_truth = keep_truth
        width = truth_width(robot.n_cables)
        self._truth = TruthStore(width)
        self._row = np.empty(width)
        self._truth_log = TruthLogWriter(truth_log, width) if truth_log is not None else None
        self._wall0 = time.time()
        self.io = BusIO(bus, self.stats, can_log=can_log, log_clock=self.log_clock,
                        stamp_received=lockstep)
        self.slaves.reuse_messages = self.io.recorder is None   # the CAN log queues messages
        self._late: list[can.Message] = []      # a delay fault's TPDOs, out of the window
        self.late_cycle = self.late_sent = -1   # cycles whose TPDOs were held / went out
        self._torque = np.zeros(robot.n_cables)
        self._enabled = np.zeros(robot.n_cables, dtype=bool)
        self._started = False
        self._cycle = -1             # un-wrapped SYNC count
        self._last_sync = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cycle_event = threading.Condition()
        self._period_acc_ns = self._cpu0 = self._boot_ns = 0
        self._duration: float | None = None
        self._wall_deadline: float | None = None
        self._idle_timeout: float | None = None
        self._last_sync_wall = 0.0
        self._closed = False

    def _slave_network(self, cfg: CanopenConfig) -> SlaveNetwork:
        absent = frozenset(f.device for f in self.faults if f.kind == "node-absent")
        wrong = frozenset(f.device for f in self.faults if f.kind == "wrong-identity")
        drives = cfg.roles["drive"].nodes
        self.devices.absent(frozenset(i for i, n in enumerate(drives) if n in absent))
        return SlaveNetwork(cfg, self.devices, self.config.physics_rate_hz,
                            self.plant.motor_torques, absent=absent, wrong_identity=wrong)

    # -- construction from a whole config ------------------------------------------------
    @classmethod
    def from_config(cls, cfg: Any, bus: can.BusABC, **kwargs: Any) -> Emulator:
        """From a `tools.config_loader.Config`: the robot, the emulator section, the runner
        keys (faults, command timeout, seed; keyword arguments override), the CANopen
        network."""
        run = cfg.emulator_run
        kwargs.setdefault("faults", run.faults)
        kwargs.setdefault("command_timeout_cycles", run.command_timeout_cycles)
        kwargs.setdefault("seed", run.seed)
        if "canopen" not in kwargs:
            kwargs["canopen"] = canopen_config_of(cfg.raw, cfg.path.parent)
        return cls(cfg.robot, cfg.emulator, bus, **kwargs)

    # -- accessors -----------------------------------------------------------------------
    @property
    def cycle(self) -> int:
        """The un-wrapped count of the last SYNC answered (-1 before the first)."""
        return self._cycle

    @property
    def time(self) -> float:
        """Emulator time (s): physics steps × physics_dt since the first SYNC."""
        return self.plant.time

    def truth_at(self, cycle: int) -> TruthRecord:
        """The ground truth when SYNC ``cycle`` (un-wrapped count) was answered."""
        return record_from_row(self._truth.row_of(cycle))

    def truth_arrays(self) -> dict[str, np.ndarray]:
        """Every recorded cycle's truth as named arrays (see `truth_fields`)."""
        return split_rows(self._truth.rows())

    def wait_for_cycle(self, cycle: int, timeout: float) -> bool:
        """Block until SYNC ``cycle`` was answered (True) or ``timeout`` s passed (False);
        raises `RuntimeError` when the emulator thread died."""
        with self._cycle_event:
            self._cycle_event.wait_for(
                lambda: self._cycle >= cycle or self.error is not None, timeout)
        if self.error is not None:
            raise RuntimeError(f"the emulator thread failed: {self.error!r}") from self.error
        return self._cycle >= cycle

    def late_pending(self, cycle: int) -> bool:
        """The answer of SYNC ``cycle`` held TPDOs (delay) that have not gone out yet."""
        return self.late_cycle == cycle and self.late_sent < cycle

    def wait_late(self, cycle: int, timeout: float) -> bool:
        """Block until the TPDOs held at SYNC ``cycle`` went out (True) or ``timeout``."""
        with self._cycle_event:
            return self._cycle_event.wait_for(
                lambda: self.late_sent >= cycle or self.error is not None, timeout)

    def _release_late(self) -> None:     # after the master's window (module docstring)
        self.slaves.release_late(self._late)
        self.io.send(self._late)
        with self._cycle_event:
            self.late_sent = self.late_cycle
            self._cycle_event.notify_all()

    def period_costs(self) -> np.ndarray:
        """Physics cost (ns) of each control period so far (the last 65536)."""
        n = min(self.stats.syncs if self.lockstep else self._periods_done(), _COST_RING)
        return self.period_costs_ns[:n].copy()

    def _periods_done(self) -> int:
        return self.plant.steps // self.steps_per_cycle

    # -- thread control ------------------------------------------------------------------
    def start(self) -> Emulator:
        """Run in a background thread (the devices boot at once)."""
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._thread_main, name="cdrpr-emulator",
                                        daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        """Ask `run` / the thread to return (safe from signal handlers and other threads)."""
        self._stop.set()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread, close the logs (the bus stays open: it is the caller's)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                raise RuntimeError("emulator thread did not stop")
            self._thread = None
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._truth_log is not None:
            self._truth_log.close()
        self.io.close()

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def _thread_main(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # surfaced through .error and wait_for_cycle
            self.error = exc
            with self._cycle_event:
                self._cycle_event.notify_all()

    def run(self, duration: float | None = None, wall_timeout: float | None = None,
            idle_timeout: float | None = None) -> None:
        """Run in the calling thread until `stop` (from another thread), ``duration``
        seconds of emulator time, ``wall_timeout`` seconds of wall time, or ``idle_timeout``
        seconds of wall time without a SYNC (the controller is gone)."""
        self._duration = duration
        self._wall_deadline = (None if wall_timeout is None
                               else time.monotonic() + wall_timeout)
        self._idle_timeout = idle_timeout
        self._last_sync_wall = time.monotonic()
        self._boot_ns = time.perf_counter_ns()
        self.slaves.boot()
        self.flush()
        try:
            self._run_loop()
        finally:
            if self._started:
                self.stats.cpu_ns = time.thread_time_ns() - self._cpu0

    def _should_stop(self) -> bool:
        if self._stop.is_set():
            return True
        if self._duration is not None and self.plant.time >= self._duration - 1e-12:
            return True
        if self._wall_deadline is None and self._idle_timeout is None:
            return False
        now = time.monotonic()
        if self._wall_deadline is not None and now > self._wall_deadline:
            return True
        return (self._idle_timeout is not None
                and now - self._last_sync_wall > self._idle_timeout)

    # -- I/O -----------------------------------------------------------------------------
    def log_clock(self) -> float:
        """Log timestamps: emulator time in lockstep (deterministic), else wall time."""
        if self.lockstep:
            return self._wall0 + self.plant.time
        return time.time()

    def flush(self) -> None:
        """Send the devices' queued frames (one batch on a bridge client)."""
        self.io.send(self.devices.outbox)

    def _canopen_frame(self, msg: can.Message) -> bool:
        """NMT, SDO and enabled RPDOs to the CANopen side (True: handled there)."""
        if msg.arbitration_id not in self.slaves.rx_ids:
            return False
        self.slaves.receive(msg, self.plant.steps)
        self.io.send(self.slaves.outbox, batch=False)     # the answers, at once
        return True

    def _idle_heartbeats(self, next_ns: int) -> int:
        """Before the first SYNC: heartbeats on the wall clock (the controller waits for
        them before it starts); returns the next due time."""
        now = time.perf_counter_ns()
        if now >= next_ns:
            out = self.devices.outbox
            pending = list(out)      # frames queued for the first SYNC stay queued
            out.clear()
            dt_ns = round(1e9 / self.config.physics_rate_hz)
            self.slaves.heartbeats((now - self._boot_ns) // dt_ns)
            self.flush()
            out.extend(pending)
            due = self.slaves.next_heartbeat()
            next_ns = (now + round(POLL_S * 1e9) if due is None
                       else self._boot_ns + due * dt_ns)
        return next_ns

    # -- the cycle -----------------------------------------------------------------------
    def apply_inputs(self) -> None:
        """The drives' commanded torques and power stages reach the plant."""
        self.devices.drive_inputs(self._torque, self._enabled)
        self.plant.set_drive_inputs(self._torque, self._enabled)

    def advance(self, steps: int) -> None:
        """``steps`` physics steps, in chunks that end on control-period boundaries, with the
        drives' timeouts and the due periodic frames and fault events after each chunk."""
        n = self.steps_per_cycle
        plant = self.plant
        while steps > 0:
            chunk = min(steps, n - plant.steps % n)
            t0 = time.perf_counter_ns()
            plant.step(chunk)
            dt = time.perf_counter_ns() - t0
            self.stats.physics_ns += dt
            self.stats.physics_steps += chunk
            self._period_acc_ns += dt
            steps -= chunk
            if plant.steps % n == 0:
                k = plant.steps // n
                self.period_costs_ns[(k - 1) % _COST_RING] = self._period_acc_ns
                self._period_acc_ns = 0
            self.devices.after_physics(plant.steps)
            self._events()
            self.slaves.heartbeats(plant.steps)

    def _events(self) -> None:
        k = self.plant.steps // self.steps_per_cycle
        for ev in self.schedule.due_events(k):
            if ev.kind == "cable-break":
                self.plant.break_cable(ev.index)
            else:
                self.devices.apply_event(ev)

    def first_cycle(self, raw: int) -> int:
        """The un-wrapped cycle of a first SYNC carrying ``raw``: a CANopen SYNC counter
        (0x1019) runs 1..overflow from cycle 0; without counter the emulator's count is."""
        return raw - 1 if self.slaves.sync_modulus != 256 else raw

    def _count_sync(self, raw: int) -> None:
        if self._cycle < 0:
            self._cycle = self.first_cycle(raw)
        else:
            self._cycle += (raw - self._last_sync - 1) % self.slaves.sync_modulus + 1
        self._last_sync = raw

    def _answer(self, raw: int) -> None:
        """Sample and send the TPDOs (`sim.canopen_slave`) answering SYNC ``raw`` in one
        flush; record the truth."""
        plant = self.plant
        dev = self.devices
        k = plant.steps // self.steps_per_cycle
        self._events()
        dev.set_faults(self.schedule.state(k))
        self.slaves.heartbeats(plant.steps)
        net = self.slaves
        if net.late_pending:               # no command came: before this answer (on_sync)
            self.late_sent = self.late_cycle
        net.counts, net.tensions = dev.sensor_readings(plant.encoder_counts(),
                                                       plant.measured_tensions())
        if net.sync_active:
            net.on_sync(plant.steps, raw)
        self.flush()
        self._count_sync(raw)
        if net.late_pending:
            self.late_cycle = self._cycle
        self.stats.syncs += 1
        if self._idle_timeout is not None:
            self._last_sync_wall = time.monotonic()
        self.stats.cpu_ns = time.thread_time_ns() - self._cpu0
        if self._keep_truth or self._truth_log is not None:
            truth_row(self._cycle, raw, plant, dev.states(), self._row)
            if self._keep_truth:
                self._truth.append(self._row)
            if self._truth_log is not None:
                self._truth_log.write(self._row, time.time())
        with self._cycle_event:
            self._cycle_event.notify_all()

    def next_due_step(self) -> int:
        """The next physics step the wall-clock loop must wake for: the next control-period
        boundary (latched fault events, the lateness record), or an earlier heartbeat or
        command timeout."""
        n = self.steps_per_cycle
        due = (self.plant.steps // n + 1) * n
        return min(due, self.slaves.next_due, self.devices.next_due())

    def _start(self, now_ns: int) -> None:
        """The first SYNC starts the step clock: heartbeats due at step 0."""
        self._started = True
        self.clock.start(now_ns)
        self.stats.started_ns = now_ns
        self._cpu0 = time.thread_time_ns()
        self.slaves.restart_clock()
        self.slaves.heartbeats(0)

    # -- the run loop --------------------------------------------------------------------
    def _run_loop(self) -> None:
        """The one run loop, over `self.clock` (sim/emulator_clock.py): wait for a frame
        (before the first SYNC: heartbeats on the wall clock), let the clock move the physics
        to it, hand it to the CANopen side or the devices, answer a SYNC."""
        bus = self.bus
        dev = self.devices
        plant = self.plant
        clock = self.clock
        next_hb = time.perf_counter_ns()
        # a relay bus hands over its frames' bytes (no can.Message per command frame); the
        # CAN log records messages, so with one every frame is a message
        recv_frame = getattr(bus, "recv_frame", None) if self.io.recorder is None else None
        while not self._should_stop():
            if not self._started:
                next_hb = self._idle_heartbeats(next_hb)
                timeout = max(0.0, min(POLL_S, (next_hb - time.perf_counter_ns()) * 1e-9))
            else:
                timeout = clock.wait_s()
            rpdo = False
            if recv_frame is None:
                msg = bus.recv(timeout)
                if msg is None:
                    continue
                fid = msg.arbitration_id
            else:
                payload = recv_frame(timeout)
                if payload is None:
                    continue
                _, fid, _, flags = BINARY_MSG.unpack_from(payload, 1)
                # NMT and SDO become messages; an RPDO and a SYNC are read from the bytes
                rpdo = self.slaves.is_rpdo(fid) and not flags & (IS_EXT | IS_RTR | IS_ERR)
                msg = (message_of_payload(payload, is_rx=True, channel=bus.channel_info)
                       if fid in self.slaves.rx_ids and not rpdo else None)
            t_busy = time.perf_counter_ns()
            if msg is not None:
                self.io.received(msg)
            else:
                self.stats.frames_received += 1
            if self._started:
                clock.frame_arrived(t_busy)
            # commands arrive here: NMT, SDO, an RPDO (from its bytes on a relay bus)
            if rpdo:
                self.slaves.receive_rpdo(fid, payload[DATA_AT:], plant.steps)
                handled = True
            else:
                rpdo = self.slaves.is_rpdo(fid)
                handled = msg is not None and self._canopen_frame(msg)
            if rpdo and self.slaves.late_pending:
                self._release_late()
            if handled:
                sync = None
            elif msg is not None:
                sync = dev.sync_of(fid, msg.data, msg.is_extended_id,
                                   msg.is_remote_frame or msg.is_error_frame)
            else:
                sync = dev.sync_of(fid, payload[DATA_AT:], bool(flags & IS_EXT),
                                   bool(flags & (IS_RTR | IS_ERR)))
            # the devices answer a SYNC here
            if sync is not None:
                if self._started:
                    clock.sync()
                else:
                    self._start(t_busy)
                self._answer(sync)
            # a command only moves its drive's timeout later: the due step it leaves is early,
            # never late (sim/emulator_clock.py), so an RPDO reschedules nothing
            clock.frame_done(self._started and ((handled and not rpdo) or sync is not None))
            self.stats.busy_ns += time.perf_counter_ns() - t_busy
