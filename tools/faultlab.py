"""Fault runs: one lockstep run of the controller against the emulator with faults that the
emulator injects (`sim.faults`) and faults that act on the controller's side of the bus —
random frame loss, bursts of junk frames, a stalled loop, a restarted emulator — plus the
checks every fault run must pass (docs/faults.md, tests/test_faults*.py, `cdrpr soak`).

The controller's bus is wrapped, outermost first: `CommandTap` (every frame the controller
sends, decoded drive commands kept for the command-bounds check), `Restarter` (swaps the
emulator for a fresh one before a given SYNC), `JunkInjector` (unknown-id and wrong-length
frames handed to the receiver before each cycle's frames), `LossyBus` (drops a random share
of received frames, seeded), `LockstepBarrierBus` (exact lockstep receive, `sim.barrier`).
"""

from __future__ import annotations

import random
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np
from cdrpr.controller.loop import ControlLoop
from cdrpr.drivers import cia402
from cdrpr.drivers.pdo_codec import PdoCodec
from cdrpr.drivers.pdo_layout import CONTROLWORD, TARGET_TORQUE, PdoLayout
from cdrpr.drivers.pdo_receiver import EMCY_BASE, HEARTBEAT_BASE, NMT_ID, SYNC_ID
from cdrpr.sim.barrier import LockstepBarrierBus
from cdrpr.sim.faults import FaultSpec
from cdrpr.tools.config_loader import Config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import RunResult, run_lockstep

# The fault matrix of docs/faults.md (tests/test_faults_matrix.py, `cdrpr bench faults`).
# At rest: ``hold``, the fault at T = 1.0 s (tracking from 0.515 s); mid-trajectory: ``sway``,
# the fault at T = 1.8 s, 1.3 s into its start-up blend.
REST = ("hold", 1.5, 1.0)       # trajectory, tracking duration (s), fault time (s)
MID = ("sway", 2.0, 1.8)

# (fault, where, outcome, first fault event kind, detected within cycles)
MATRIX: list[tuple[str, tuple[str, float, float], str, str | None, int | None]] = [
    ("drop:2", REST, "safe_stop", "sensor_stale", 3),
    ("drop:4", MID, "safe_stop", "sensor_stale", 3),
    # a slow node: its sensor PDOs arrive after the window closed, before the next SYNC;
    # counted late and dropped, three cycles without a fresh one trip sensor_stale
    ("delay:3", REST, "safe_stop", "sensor_stale", 3),
    ("delay:6", MID, "safe_stop", "sensor_stale", 3),
    ("corrupt:1", REST, "safe_stop", "sensor_stale", 3),
    ("corrupt:7", MID, "safe_stop", "sensor_stale", 3),
    ("stuck-encoder:2", REST, "completed", None, None),   # at rest a held reading is right
    ("stuck-encoder:4", MID, "safe_stop", "fk", 12),
    ("encoder-jump:2", REST, "safe_stop", "fk", 3),
    ("encoder-jump:4", MID, "safe_stop", "fk", 3),
    ("tension-dead:5", REST, "completed", "tension_sensor", 12),
    ("tension-dead:4", MID, "completed", "tension_sensor", 25),
    ("tension-bias:5", REST, "completed", "tension_sensor", 12),
    ("tension-bias:4", MID, "completed", "tension_sensor", 40),
    # the drive's EMCY goes out at the fault, its statusword with the next status TPDO
    ("drive-fault:2", REST, "safe_stop", "emcy", 3),
    ("drive-fault:5", MID, "safe_stop", "emcy", 3),
    ("cable-break:3", REST, "safe_stop", "cable_break", 3),
    ("cable-break:1", MID, "safe_stop", "cable_break", 3),
    # cable 4 is slack (the loop's tension swings) at the instant it breaks: its winch has no
    # pull-in head start and the length evidence takes a fourth cycle (docs/faults.md)
    ("cable-break:4", MID, "safe_stop", "cable_break", 4),
    ("bus-silence", REST, "safe_stop", "sensor_stale", 3),
    ("bus-silence", MID, "safe_stop", "sensor_stale", 3),
]


class LossyBus:
    """Drops each received frame with probability ``p`` (seeded: reproducible) once
    ``start_sync`` SYNCs went out."""

    def __init__(self, bus: Any, p: float, seed: int = 0, start_sync: int = 0,
                 sync_id: int = 0x080) -> None:
        if not 0.0 <= p < 1.0:
            raise ValueError(f"loss probability must be in [0, 1), got {p!r}")
        self._bus = bus
        self._p = p
        self._start = start_sync
        self._sync_id = sync_id
        self._syncs = 0
        self._rng = random.Random(seed)
        self.dropped = 0
        self.passed = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self._sync_id:
            self._syncs += 1
        self._bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        while True:
            msg = self._bus.recv(timeout)
            if msg is None:
                return None
            if self._syncs <= self._start or self._rng.random() >= self._p:
                self.passed += 1
                return msg
            self.dropped += 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def known_ids(layout: PdoLayout) -> set[int]:
    """Every id the controller's receiver takes: the configured PDOs, every node's EMCY and
    heartbeat, SYNC and NMT (counted as another master's)."""
    pdos = (*layout.encoders, *layout.tensions, *layout.statuses, *layout.commands,
            *layout.others)
    return ({f.cob_id for f in pdos} | {SYNC_ID, NMT_ID}
            | {base + n for n in layout.heartbeat_nodes for base in (EMCY_BASE, HEARTBEAT_BASE)})


def junk_frames(layout: PdoLayout, n_unknown: int, n_wrong_length: int,
                rng: random.Random) -> list[can.Message]:
    """``n_unknown`` frames on ids the receiver does not know and ``n_wrong_length`` sensor
    PDOs of a wrong length (encoder / tension COB-IDs, 0..8 bytes but never the mapped one)."""
    known = known_ids(layout)
    free = [i for i in range(0x800) if i not in known]
    sizes = {f.cob_id: f.length for f in (*layout.encoders, *layout.tensions)}
    sensors = list(sizes)
    out = []
    for _ in range(n_unknown):
        fid = rng.choice(free)
        out.append(can.Message(arbitration_id=fid, is_extended_id=False,
                               data=bytes(rng.randrange(256) for _ in range(rng.randrange(9)))))
    for _ in range(n_wrong_length):
        fid = rng.choice(sensors)
        size = sizes[fid]
        n = rng.choice([k for k in range(9) if k != size])
        out.append(can.Message(arbitration_id=fid, is_extended_id=False,
                               data=bytes(rng.randrange(256) for _ in range(n))))
    return out


class JunkInjector:
    """Before each cycle's frames, hands the receiver a burst of junk (`junk_frames`) from
    cycle ``start`` on: as if another node flooded the bus."""

    def __init__(self, bus: Any, layout: PdoLayout, *, unknown: int, wrong_length: int,
                 start: int = 0, seed: int = 0) -> None:
        self._bus = bus
        self._layout = layout
        self._unknown, self._wrong = unknown, wrong_length
        self._start = start
        self._rng = random.Random(seed)
        self._pending: list[can.Message] = []
        self._syncs = 0
        self.injected_unknown = 0
        self.injected_wrong_length = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == SYNC_ID:
            if self._syncs >= self._start:
                self._pending = junk_frames(self._layout, self._unknown, self._wrong,
                                            self._rng)
                self.injected_unknown += self._unknown
                self.injected_wrong_length += self._wrong
            self._syncs += 1
        self._bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._pending:
            return self._pending.pop()
        return self._bus.recv(timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


class Restarter:
    """Before SYNC number ``at_sync`` is sent, stops the emulator and starts a fresh one on the
    same virtual channel (its devices boot again: boot-up heartbeats, drives disabled)."""

    def __init__(self, bus: Any, cfg: Config, emulator: Any, barrier: LockstepBarrierBus,
                 at_sync: int) -> None:
        self._bus = bus
        self._cfg = cfg
        self._emu = emulator
        self._barrier = barrier
        self._at = at_sync
        self._syncs = 0
        self.spare: Any = None
        self._spare_bus: can.BusABC | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == SYNC_ID:
            if self._syncs == self._at and self.spare is None:
                self._restart()
            self._syncs += 1
        self._bus.send(msg, timeout)

    def _restart(self) -> None:
        from cdrpr.drivers.virtual import FastVirtualBus
        from cdrpr.sim.emulator import Emulator

        old = self._emu
        old.stop()
        self._spare_bus = FastVirtualBus(channel=old.bus.channel_id)
        self.spare = Emulator.from_config(self._cfg, self._spare_bus, rate_hz=old.rate_hz,
                                          lockstep=True, faults=())
        self.spare.start()
        self._barrier.attach(self.spare)

    def close(self) -> None:
        if self.spare is not None:
            self.spare.stop()
        if self._spare_bus is not None:
            self._spare_bus.shutdown()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._bus.recv(timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


class CommandTap:
    """Keeps every drive command (RPDO) the controller sends, read back from the wire as a
    drive reads it: (cable, torque N·m = 0x6071 ‰ · 0x6076, controlword 0x6040)."""

    def __init__(self, bus: Any, codec: PdoCodec) -> None:
        self._bus = bus
        rated = codec.scales.rated_torque_mnm
        self._drives = {f.cob_id: (f.winch, struct.Struct(f.fmt), f.position(CONTROLWORD),
                                   f.position(TARGET_TORQUE), rated[f.winch] * 1e-6)
                        for f in codec.layout.commands}
        self.commands: list[tuple[int, float, int]] = []
        self.undecodable = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        drive = self._drives.get(msg.arbitration_id)
        if drive is not None:
            i, st, at_cw, at_torque, nm_per_mille = drive
            if len(msg.data) != st.size:
                self.undecodable += 1
            else:
                values = st.unpack(bytes(msg.data))
                self.commands.append((i, values[at_torque] * nm_per_mille, values[at_cw]))
        self._bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self._bus.recv(timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


@dataclass(frozen=True)
class Extras:
    """Controller-side faults of one run (all optional)."""

    loss: float = 0.0                 # share of received frames dropped
    loss_seed: int = 1
    loss_start_s: float = 1.0
    junk_unknown: int = 0             # junk frames per cycle: unknown ids ...
    junk_wrong_length: int = 0        # ... and sensor frames of a wrong length
    junk_start_s: float = 1.0
    restart_at_s: float | None = None  # the emulator restarted (fresh) at this loop time


@dataclass
class FaultRun:
    """A fault run's result and what the wrappers saw."""

    result: RunResult
    commands: list[tuple[int, float, int]]
    undecodable_commands: int
    wrappers: dict[str, Any] = field(default_factory=dict)

    @property
    def loop(self) -> ControlLoop:
        return self.result.loop


def run_fault(cfg: Config, trajectory: str, duration_s: float,
              faults: Sequence[FaultSpec] = (), extras: Extras = Extras(), *,
              can_log: str | None = None, sinks: Any = None,
              seed: int | None = None) -> FaultRun:
    """One lockstep run with emulator ``faults`` and controller-side ``extras``."""
    state: dict[str, Any] = {}

    def configure(loop: ControlLoop, emu: Any) -> None:
        rate = 1.0 / loop.period
        hw = loop.hardware
        barrier = (hw.bus if isinstance(hw.bus, LockstepBarrierBus)
                   else LockstepBarrierBus(hw.bus, emu, SYNC_ID))
        bus: Any = barrier
        if extras.loss > 0.0:
            bus = state.setdefault("loss", LossyBus(
                bus, extras.loss, extras.loss_seed, round(extras.loss_start_s * rate),
                SYNC_ID))
        if extras.junk_unknown or extras.junk_wrong_length:
            bus = state.setdefault("junk", JunkInjector(
                bus, hw.layout, unknown=extras.junk_unknown,
                wrong_length=extras.junk_wrong_length, start=round(extras.junk_start_s * rate)))
        if extras.restart_at_s is not None:
            bus = state.setdefault("restart", Restarter(bus, cfg, emu, barrier,
                                                        round(extras.restart_at_s * rate)))
        tap = CommandTap(bus, hw.codec)
        state["tap"] = tap
        hw.bus = tap

    try:
        result = run_lockstep(cfg, ControllerChoice(trajectory=trajectory), duration_s,
                              faults=faults, seed=seed, sinks=sinks, can_log=can_log,
                              configure=configure)
    finally:
        if "restart" in state:
            state["restart"].close()
    tap: CommandTap = state["tap"]
    return FaultRun(result, tap.commands, tap.undecodable, state)


def command_violations(run: FaultRun, u_min: np.ndarray, u_max: np.ndarray,
                       drum_radius: float) -> list[str]:
    """Every drive command on the bus whose torque is outside [u_min, u_max] · r — except a
    zero torque with a controlword that does not enable operation (a drive being disabled) —
    and every recorded commanded tension outside [u_min, u_max]. Empty when all is well."""
    bad = []
    tol = 1e-6 * drum_radius + 1e-12     # the codec's 1 µN float tolerance (it rounds inwards)
    for n, (i, torque, cw) in enumerate(run.commands):
        if torque == 0.0 and not cia402.is_enable_operation(cw):
            continue
        lo, hi = u_min[i] * drum_radius - tol, u_max[i] * drum_radius + tol
        if not lo <= torque <= hi:
            bad.append(f"bus command {n}: drive {i + 1} torque {torque} N·m outside "
                       f"[{lo:.4f}, {hi:.4f}] (controlword 0x{cw:02X})")
    rec = run.loop.record
    u = rec.tensions_cmd[:rec.cycles]
    if u.size and (np.any(u < u_min - 1e-9) or np.any(u > u_max + 1e-9)):
        k = int(np.flatnonzero(np.any((u < u_min - 1e-9) | (u > u_max + 1e-9), axis=1))[0])
        bad.append(f"recorded command at cycle {k}: {u[k].tolist()}")
    if run.undecodable_commands:
        bad.append(f"{run.undecodable_commands} drive commands did not decode")
    return bad

