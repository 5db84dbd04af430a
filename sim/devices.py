"""The emulated prototype's devices behind one bus: per winch i (1..m) a drive, an absolute
encoder and a tension sensor, their node ids from the configured ``canopen:`` section.

What a device does on the bus is CANopen (`sim.canopen_slave`: NMT, SDO, heartbeats, the
PDOs the master mapped); what is kept here is the part shared by all nodes of a winch:

- the drives' CiA 402 state machines (`sim.drive.Drive`): commands act at once; no command
  for more than ``command_timeout_cycles`` control periods while enabled: FAULT with error
  0x8250 (command timeout) and an EMCY;
- EMCY (0x080 + drive node): on a drive fault (its error code, error register bit 0 and, for
  a timeout, bit 4), and with error code 0 when the fault is reset (CiA 301);
- the faults of `sim.faults`: the frame faults (drop, bus-silence) silence a winch's frames
  (`emit`); the reading faults (stuck-encoder, encoder-jump, tension-dead, tension-bias) act
  on the readings once per SYNC (`sensor_readings`); drive-fault is an event
  (`apply_event`; cable-break is the plant's);
- one outbox: every frame is queued in `Devices.outbox` for the emulator to send (many
  python-can buses on one virtual channel slow the virtual bus down).

Time is the plant's physics step counter, never the wall clock: the same inputs give the same
frames, in the same order.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.cia402 import DriveState
from cdrpr.sim.drive import ERR_REG_COMMUNICATION, ERR_REG_GENERIC, Drive
from cdrpr.sim.faults import ENCODER_JUMP_M, NO_FAULTS, TENSION_BIAS_FACTOR, FaultSpec, FaultState
from cdrpr.sim.run_config import DEFAULT_COMMAND_TIMEOUT_CYCLES

DRIVE_FAULT_ERROR = cia402.ERROR_HARDWARE   # the error code of an injected drive-fault
SYNC_ID = 0x080
EMCY_BASE = 0x080
HEARTBEAT_BASE = 0x700


def heartbeat(node_id: int, state: int) -> can.Message:
    """A heartbeat (or, with state 0, the boot-up message) of ``node_id`` (CiA 301)."""
    return can.Message(arbitration_id=HEARTBEAT_BASE + node_id, data=bytes((state & 0x7F,)),
                       is_extended_id=False)


@dataclass(frozen=True)
class DeviceTiming:
    """The devices' periods in physics steps."""

    steps_per_cycle: int
    command_timeout_steps: int

    @classmethod
    def of(cls, steps_per_cycle: int,
           command_timeout_cycles: int = DEFAULT_COMMAND_TIMEOUT_CYCLES) -> DeviceTiming:
        if command_timeout_cycles < 1:
            raise ValueError(f"command timeout must be >= 1 cycle, got {command_timeout_cycles}")
        return cls(steps_per_cycle, command_timeout_cycles * steps_per_cycle)


class Devices:
    """Every device of the m winches, behind one bus (see the module docstring).

    The emulator calls `drive_inputs` before the physics advances, `after_physics` when it
    has, `sensor_readings` on SYNC; the CANopen side calls `control` with a drive's command;
    then the emulator sends and clears `outbox`.
    """

    def __init__(self, drive_nodes: tuple[int, ...], timing: DeviceTiming,
                 metres_per_count: np.ndarray) -> None:
        m = len(drive_nodes)
        self.n = m
        self.timing = timing
        self.drives = [Drive(i, timing.command_timeout_steps) for i in range(m)]
        self.outbox: list[can.Message] = []
        self.faults: FaultState = NO_FAULTS
        self._emcy_ids = tuple(EMCY_BASE + n for n in drive_nodes)
        self._emcy_silent = [False] * m              # the drive node is absent
        self._jump_counts = [round(ENCODER_JUMP_M / float(x)) for x in metres_per_count]
        self._stuck: list[int | None] = [None] * m
        self._counts_read = np.zeros(m, dtype=np.int64)   # readings with the faults applied
        self._tensions_read = np.zeros(m)
        self._last_sync = 0
        #: counters: frames received, bad and unexpected frames, frames suppressed or altered
        self.stats = {"sync": 0, "bad_frames": 0, "ignored_frames": 0, "dropped": 0,
                      "delayed": 0, "corrupted": 0, "emcy": 0, "command_timeouts": 0}
        #: a drive's torque or power stage may have changed since `drive_inputs` last ran
        self.inputs_changed = True

    # -- output funnel -------------------------------------------------------------------
    def silenced(self, winch: int) -> bool:
        """Winch ``winch``'s devices send nothing now (drop, bus-silence)."""
        f = self.faults
        return f.bus_silence or f.drop[winch]

    def emit(self, msg: can.Message, winch: int) -> None:
        """Queue a frame of winch ``winch``'s devices unless a fault silences them."""
        if self.silenced(winch):
            self.stats["dropped"] += 1
            return
        self.outbox.append(msg)

    def absent(self, drive_winches: frozenset[int]) -> None:
        """Winches whose drive node is not on the bus (node-absent): no EMCY of theirs."""
        self._emcy_silent = [i in drive_winches for i in range(self.n)]

    # -- input ---------------------------------------------------------------------------
    def sync_of(self, fid: int, data: bytes | bytearray, extended: bool = False,
                not_data: bool = False) -> int | None:
        """A frame the CANopen side does not listen to: a SYNC gives its counter (0x1019),
        or without one (empty) the next count modulo 256; a malformed SYNC (remote, error,
        over one byte) is counted bad, any other frame ignored (None)."""
        if fid != SYNC_ID or extended:
            self.stats["ignored_frames"] += 1
            return None
        if not_data or len(data) > 1:
            self.stats["bad_frames"] += 1
            return None
        self.stats["sync"] += 1
        self._last_sync = data[0] if data else (self._last_sync + 1) & 0xFF
        return self._last_sync

    def control(self, i: int, torque_nm: float, control: int, step: int) -> None:
        """Drive i gets a torque (N·m) and a controlword (its low byte) at ``step`` (from
        its RPDO or an SDO write of 0x6040 / 0x6071)."""
        d = self.drives[i]
        self.inputs_changed = True
        was_fault = d.state == DriveState.FAULT
        d.command(torque_nm, control, step)
        if was_fault and d.state != DriveState.FAULT:
            self._emcy(i, cia402.ERROR_NONE, 0)

    # -- plant coupling ------------------------------------------------------------------
    def drive_inputs(self, torque: np.ndarray, enabled: np.ndarray) -> None:
        """Fill the plant's inputs (torque command N·m, power stage on) from the drives."""
        for i, d in enumerate(self.drives):
            torque[i] = d.torque
            enabled[i] = d.enabled
        self.inputs_changed = False

    def after_physics(self, step: int) -> None:
        """Command timeouts, checked whenever the physics advanced to ``step``."""
        for i, d in enumerate(self.drives):
            if d.timed_out(step):
                d.fault(cia402.ERROR_COMMAND_TIMEOUT, ERR_REG_GENERIC | ERR_REG_COMMUNICATION)
                self.stats["command_timeouts"] += 1
                self.inputs_changed = True
                self._emcy(i, d.error_code, d.error_register)

    def next_due(self) -> int:
        """The first physics step at which a command timeout comes due (the wall-clock
        emulator sleeps until then, or until a frame arrives)."""
        due = 1 << 62
        for d in self.drives:
            if d.state == DriveState.OPERATION_ENABLED:
                t = d.last_command_step + d.timeout_steps + 1
                if t < due:
                    due = t
        return due

    def apply_event(self, fault: FaultSpec) -> None:
        """A latched fault on the device side (drive-fault); cable-break is the plant's."""
        if fault.kind == "drive-fault":
            i = fault.index
            d = self.drives[i]
            d.fault(DRIVE_FAULT_ERROR)
            self.inputs_changed = True
            self._emcy(i, d.error_code, d.error_register)

    def _emcy(self, i: int, code: int, register: int) -> None:
        if self._emcy_silent[i]:
            return
        self.stats["emcy"] += 1
        data = code.to_bytes(2, "little") + bytes((register & 0xFF,)) + bytes(5)
        self.emit(can.Message(arbitration_id=self._emcy_ids[i], data=data,
                              is_extended_id=False), i)

    # -- SYNC ----------------------------------------------------------------------------
    def set_faults(self, faults: FaultState) -> None:
        self.faults = faults

    def sensor_readings(self, counts: np.ndarray,
                        tensions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders and tension sensors read at this SYNC: the plant's readings with
        the reading faults applied (stuck-encoder, encoder-jump, tension-dead, tension-bias).
        Call once per SYNC (a stuck encoder holds the counts of the first SYNC of its
        fault)."""
        f = self.faults
        stuck = self._stuck
        if f is not NO_FAULTS or any(h is not None for h in stuck):
            c_out = self._counts_read
            t_out = self._tensions_read
            c_out[:] = counts
            t_out[:] = tensions
            for i in range(self.n):
                if f.stuck_encoder[i]:
                    held = stuck[i]
                    if held is None:
                        stuck[i] = held = int(counts[i])
                    c_out[i] = held
                elif stuck[i] is not None:
                    stuck[i] = None
                if f.encoder_jump[i]:
                    c_out[i] += self._jump_counts[i]
                if f.tension_dead[i]:
                    t_out[i] = 0.0
                elif f.tension_bias[i]:
                    t_out[i] *= TENSION_BIAS_FACTOR
            return c_out, t_out
        return counts, tensions

    def states(self) -> tuple[int, ...]:
        return tuple(int(d.state) for d in self.drives)
