"""The emulated prototype's CAN devices, speaking exactly the frame map (`config/cdrpr.dbc`).

Per winch i (1..8): an absolute encoder (node 0x10 + i), a tension sensor (node 0x20 + i) and
a drive (node i). All 24 nodes sit behind one bus object: `Devices.receive` dispatches an
incoming frame by id, and every outgoing frame is queued in `Devices.outbox` for the emulator
to send (many python-can buses on one virtual channel slow the virtual bus down).

- Encoder / tension sensor: answer SYNC with the plant's reading and the SYNC's Cycle.
  A tension reading beyond the frame's range is clipped to it with Status WARNING (the cell
  saturates at what its frame can carry).
- Drive: the CiA 402 state machine (`Drive`). The target torque is taken only in OPERATION
  ENABLED; in QUICK STOP ACTIVE the drive keeps the torque it had when the quick stop began;
  every other state leaves the power stage off. No command for more than
  ``command_timeout_cycles`` control periods while enabled: FAULT with error 0x8250
  (command timeout) and an EMCY. Status frames on every change and every
  ``GenMsgCycleTime`` of DRIVE_STATUS (100 ms in the shipped map).
- Every node: NMT, boot-up and heartbeats are the node's CANopen side (`sim.canopen_slave`),
  which also serves each node's object dictionary over SDO.
- EMCY: on a drive fault (its error code, error register bit 0 and, for a timeout, bit 4),
  and with error code 0 when the fault is reset (CiA 301).

Faults of `sim.faults` act here, on the frames (drop, delay, corrupt, bus-silence) and on the
readings (stuck-encoder, encoder-jump, tension-dead, tension-bias); drive-fault and cable-break
are events (`Devices.apply_event`).

Time is the plant's physics step counter, never the wall clock: the same inputs give the same
frames, in the same order.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.cia402 import DriveState
from cdrpr.drivers.codec import (
    STRUCTS,
    Codec,
    DecodeError,
    DriveCommandFrame,
    SyncFrame,
)
from cdrpr.drivers.frames import FrameKind, FrameMap
from cdrpr.sim.faults import ENCODER_JUMP_M, NO_FAULTS, TENSION_BIAS_FACTOR, FaultSpec, FaultState
from cdrpr.sim.run_config import DEFAULT_COMMAND_TIMEOUT_CYCLES

N = 8
DRIVE_FAULT_ERROR = cia402.ERROR_HARDWARE   # the error code of an injected drive-fault
_ERR_REG_GENERIC = 0x01
_ERR_REG_COMMUNICATION = 0x10

_S = DriveState
_POWERED = frozenset({_S.READY_TO_SWITCH_ON, _S.SWITCHED_ON, _S.OPERATION_ENABLED,
                      _S.QUICK_STOP_ACTIVE})


@dataclass(frozen=True)
class DeviceTiming:
    """Periods of the devices' periodic frames, in physics steps (from the frame map; the
    heartbeat's is each node's 0x1017, `sim.canopen_slave`)."""

    steps_per_cycle: int
    command_timeout_steps: int
    status_period_steps: int

    @classmethod
    def from_map(cls, frame_map: FrameMap, physics_rate_hz: float, steps_per_cycle: int,
                 command_timeout_cycles: int = DEFAULT_COMMAND_TIMEOUT_CYCLES) -> DeviceTiming:
        if command_timeout_cycles < 1:
            raise ValueError(f"command timeout must be >= 1 cycle, got {command_timeout_cycles}")
        st = frame_map.by_id[frame_map.drive_status_ids[0]].period_s
        if st is None:
            raise ValueError(f"{frame_map.path}: DRIVE_STATUS frames need a GenMsgCycleTime")
        return cls(steps_per_cycle, command_timeout_cycles * steps_per_cycle,
                   max(1, round(st * physics_rate_hz)))


class Drive:
    """The CiA 402 power drive state machine of one winch (torque mode).

    Controlword decoding (bits 0-3 and 7), in CiA 402's priority: fault reset (a 0→1 edge of
    bit 7, only in FAULT) → disable voltage (bit 1 clear) → quick stop (bit 2 clear) →
    shutdown / switch on / enable operation. "Switch on + enable operation" (0x0F) from
    READY TO SWITCH ON goes through SWITCHED ON to OPERATION ENABLED at once (3 + 4).
    """

    def __init__(self, index: int, timeout_steps: int) -> None:
        self.index = index
        self.timeout_steps = timeout_steps
        self.state = _S.SWITCH_ON_DISABLED
        self.error_code = cia402.ERROR_NONE
        self.error_register = 0
        self.target = 0.0          # N·m, accepted only in OPERATION ENABLED
        self.hold = 0.0            # N·m kept in QUICK STOP ACTIVE
        self.last_command_step = 0
        self.last_cycle = 0        # the Cycle of the last SYNC seen
        self.commands = 0          # command frames received
        self.ignored = 0           # command torques ignored (drive not enabled)
        self._reset_bit = False

    @property
    def enabled(self) -> bool:
        """The power stage is on (torque flows)."""
        return self.state == _S.OPERATION_ENABLED or self.state == _S.QUICK_STOP_ACTIVE

    @property
    def torque(self) -> float:
        if self.state == _S.OPERATION_ENABLED:
            return self.target
        if self.state == _S.QUICK_STOP_ACTIVE:
            return self.hold
        return 0.0

    def _enter(self, state: DriveState, step: int) -> None:
        if state == _S.OPERATION_ENABLED and self.state != _S.OPERATION_ENABLED:
            self.last_command_step = step
        if state == _S.QUICK_STOP_ACTIVE and self.state == _S.OPERATION_ENABLED:
            self.hold = self.target
        if state != _S.OPERATION_ENABLED:
            self.target = 0.0
        self.state = state

    def command(self, torque: float, control: int, step: int) -> None:
        """One DRIVE_CMD frame at physics step ``step``."""
        self.commands += 1
        self.last_command_step = step
        s = self.state
        edge = bool(control & cia402.CW_FAULT_RESET) and not self._reset_bit
        self._reset_bit = bool(control & cia402.CW_FAULT_RESET)
        if s == _S.FAULT:
            if edge:
                self.error_code = cia402.ERROR_NONE
                self.error_register = 0
                self._enter(_S.SWITCH_ON_DISABLED, step)            # 15
        elif not control & cia402.CW_ENABLE_VOLTAGE:
            if s in _POWERED:
                self._enter(_S.SWITCH_ON_DISABLED, step)            # 7, 9, 10, 12
        elif not control & cia402.CW_QUICK_STOP:
            if s == _S.OPERATION_ENABLED:
                self._enter(_S.QUICK_STOP_ACTIVE, step)             # 11
            elif s in (_S.READY_TO_SWITCH_ON, _S.SWITCHED_ON):
                self._enter(_S.SWITCH_ON_DISABLED, step)            # 7, 10
        elif not control & cia402.CW_SWITCH_ON:                     # shutdown
            if s in (_S.SWITCH_ON_DISABLED, _S.SWITCHED_ON, _S.OPERATION_ENABLED):
                self._enter(_S.READY_TO_SWITCH_ON, step)            # 2, 6, 8
        elif not control & cia402.CW_ENABLE_OPERATION:              # switch on / disable op.
            if s in (_S.READY_TO_SWITCH_ON, _S.OPERATION_ENABLED):
                self._enter(_S.SWITCHED_ON, step)                   # 3, 5
        else:                                                       # enable operation
            if s in (_S.READY_TO_SWITCH_ON, _S.SWITCHED_ON, _S.QUICK_STOP_ACTIVE):
                self._enter(_S.OPERATION_ENABLED, step)             # (3 +) 4, 16
        if self.state == _S.OPERATION_ENABLED:
            self.target = torque
        elif torque != 0.0:
            self.ignored += 1

    def timed_out(self, step: int) -> bool:
        """True once the drive has been enabled without a command for longer than allowed."""
        return (self.state == _S.OPERATION_ENABLED
                and step - self.last_command_step > self.timeout_steps)

    def fault(self, error_code: int, register: int = _ERR_REG_GENERIC) -> None:
        """Fault reaction: the power stage goes off, the state is FAULT until a reset."""
        self.error_code = error_code
        self.error_register = register
        self.target = 0.0
        self.hold = 0.0
        self.state = _S.FAULT


class Devices:
    """Every device of the 8 winches, behind one bus (see the module docstring).

    The emulator calls, per control cycle: `receive` for each incoming frame (commands act
    at once on the drives' state machines), `drive_inputs` before the physics advances,
    `after_physics` when it has, `answer_sync` on SYNC; `periodic` whenever the physics time
    advanced; then sends and clears `outbox`.
    """

    def __init__(self, codec: Codec, frame_map: FrameMap, timing: DeviceTiming,
                 metres_per_count: np.ndarray) -> None:
        self.codec = codec
        self.frame_map = frame_map
        self.timing = timing
        self.drives = [Drive(i, timing.command_timeout_steps) for i in range(N)]
        self.outbox: list[can.Message] = []
        self.faults: FaultState = NO_FAULTS
        fm = frame_map
        self._sync_id = fm.sync_id
        self._cmd_index = {fid: i for i, fid in enumerate(fm.drive_cmd_ids)}
        self._silent_ids: frozenset[int] = frozenset()   # frames of absent nodes
        self._jump_counts = [round(ENCODER_JUMP_M / float(m)) for m in metres_per_count]
        ten = fm.signal(FrameKind.TENSION, "Tension")
        self._ten_lo = ten.raw_min * ten.scale
        self._ten_hi = ten.raw_max * ten.scale
        tq = fm.signal(FrameKind.DRIVE_STATUS, "ActualTorque")
        self._tq_lo = tq.raw_min * tq.scale
        self._tq_hi = tq.raw_max * tq.scale
        enc = fm.signal(FrameKind.ENCODER, "Counts")
        self._enc_lo, self._enc_hi = enc.raw_min, enc.raw_max
        self._enc_struct = STRUCTS[FrameKind.ENCODER]
        self._ten_struct = STRUCTS[FrameKind.TENSION]
        self._enc_bad_raw = enc.raw_min - 1          # just outside the DBC range
        self._ten_bad_raw = ten.raw_max + 1
        self._stuck: list[int | None] = [None] * N
        self._counts_read = np.zeros(N, dtype=np.int64)   # readings with the faults applied
        self._tensions_read = np.zeros(N)
        # winches whose encoder / tension sensor / drive send their CANopen TPDO instead of
        # the frame map's frame (`sim.canopen_slave` sets them: TPDO1 valid, OPERATIONAL)
        self.pdo_encoder = [False] * N
        self.pdo_tension = [False] * N
        self.pdo_drive = [False] * N
        self.frame_map_sync = True     # the last SYNC carried a cycle byte
        self._delayed: list[deque[can.Message]] = [deque() for _ in range(N)]
        self._sent_state = [-1] * N                  # last state put in a status frame
        self._next_status = 0
        self._last_cycle = 0
        #: counters: frames received per kind, bad and unexpected frames, frames suppressed
        self.stats = {"sync": 0, "drive_cmd": 0, "bad_frames": 0, "ignored_frames": 0,
                      "dropped": 0, "delayed": 0, "corrupted": 0, "emcy": 0,
                      "command_timeouts": 0}
        self.last_error: str | None = None
        #: a drive's torque or power stage may have changed since `drive_inputs` last ran
        self.inputs_changed = True

    # -- output funnel -------------------------------------------------------------------
    def _emit(self, msg: can.Message, winch: int) -> None:
        """Queue a frame of winch ``winch``'s devices unless a fault silences them."""
        f = self.faults
        if f.bus_silence or f.drop[winch] or (
                self._silent_ids and msg.arbitration_id in self._silent_ids):
            self.stats["dropped"] += 1
            return
        self.outbox.append(msg)

    def absent(self, nodes: frozenset[int]) -> None:
        """Nodes that are not on the bus (fault node-absent): none of their frames is sent."""
        fm = self.frame_map
        ids = set()
        for i in range(N):
            if fm.drive_node_ids[i] in nodes:
                ids.update((fm.drive_status_ids[i], fm.emcy_ids["drive"][i]))
            if fm.encoder_node_ids[i] in nodes:
                ids.add(fm.encoder_ids[i])
            if fm.tension_node_ids[i] in nodes:
                ids.add(fm.tension_ids[i])
        self._silent_ids = frozenset(ids)

    # -- input ---------------------------------------------------------------------------
    def receive(self, msg: can.Message, step: int) -> SyncFrame | None:
        """Handle one incoming frame at physics step ``step``; a SYNC is returned (the
        emulator's clock acts on it), everything else is handled here."""
        return self.receive_data(msg.arbitration_id, msg.data, step, msg.is_extended_id,
                                 msg.is_remote_frame or msg.is_error_frame)

    def receive_data(self, fid: int, data: bytes | bytearray, step: int,
                     extended: bool = False, not_data: bool = False) -> SyncFrame | None:
        """`receive` of a frame given by its fields (`Codec.decode_data`)."""
        if fid == self._sync_id and not data and not extended and not not_data:
            # a CANopen SYNC without counter (0x1019 = 0): the next cycle, answered by the
            # nodes' TPDOs only (the frame map's devices answer their own SYNC)
            self.stats["sync"] += 1
            self.frame_map_sync = False
            cycle = (self._last_cycle + 1) & 0xFF
            self.sync_seen(cycle)
            return SyncFrame(cycle)
        if fid == self._sync_id or fid in self._cmd_index:
            try:
                frame = self.codec.decode_data(fid, data, extended, not_data)
            except DecodeError as exc:
                self.stats["bad_frames"] += 1
                self.last_error = str(exc)
                return None
            if isinstance(frame, SyncFrame):
                self.stats["sync"] += 1
                self.frame_map_sync = True
                self.sync_seen(frame.cycle)
                return frame
            assert isinstance(frame, DriveCommandFrame)
            self.stats["drive_cmd"] += 1
            self._on_command(frame, step)
            return None
        self.stats["ignored_frames"] += 1
        return None

    def _on_command(self, cmd: DriveCommandFrame, step: int) -> None:
        self.control(cmd.index, cmd.torque_nm, cmd.control, step)

    def control(self, i: int, torque_nm: float, control: int, step: int) -> None:
        """Drive i gets a torque (N·m) and a controlword (its low byte) at ``step``: from a
        DRIVE_CMD frame, or from the drive's CANopen objects (RPDO or SDO)."""
        d = self.drives[i]
        self.inputs_changed = True
        was_fault = d.state == _S.FAULT
        d.command(torque_nm, control, step)
        if was_fault and d.state != _S.FAULT:
            self._emcy(i, cia402.ERROR_NONE, 0)
        self._status_if_changed(i)

    def silenced(self, winch: int) -> bool:
        """Winch ``winch``'s devices send nothing now (drop, bus-silence)."""
        f = self.faults
        return f.bus_silence or f.drop[winch]

    def emit(self, msg: can.Message, winch: int) -> None:
        """Queue a frame of winch ``winch``'s devices (their CANopen side's heartbeats and
        boot-ups) among the others, unless a fault silences them."""
        self._emit(msg, winch)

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
                d.fault(cia402.ERROR_COMMAND_TIMEOUT,
                        _ERR_REG_GENERIC | _ERR_REG_COMMUNICATION)
                self.stats["command_timeouts"] += 1
                self.inputs_changed = True
                self._emcy(i, d.error_code, d.error_register)
                self._status_if_changed(i)

    def next_due(self) -> int:
        """The first physics step at which a periodic status frame or a command timeout
        comes due (the wall-clock emulator sleeps until then, or until a frame arrives)."""
        due = self._next_status
        for d in self.drives:
            if d.state == _S.OPERATION_ENABLED:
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
            self._status_if_changed(i)

    def _emcy(self, i: int, code: int, register: int) -> None:
        self.stats["emcy"] += 1
        self._emit(self.codec.emcy(self.frame_map.drive_node_ids[i], code, register), i)

    def _status(self, i: int, torque: float) -> None:
        if self.pdo_drive[i]:
            return                 # the drive speaks its TPDO (statusword, torque actual)
        d = self.drives[i]
        t = min(self._tq_hi, max(self._tq_lo, torque if d.enabled else 0.0))
        self._sent_state[i] = int(d.state)
        self._emit(self.codec.drive_status(i, int(d.state), t, d.error_code, d.last_cycle), i)

    def _status_if_changed(self, i: int) -> None:
        if self._sent_state[i] != int(self.drives[i].state):
            self._status(i, self.drives[i].torque)

    # -- periodic frames -----------------------------------------------------------------
    def boot(self) -> None:
        """A first status of every drive (after the nodes' boot-ups)."""
        for i in range(N):
            self._status(i, 0.0)

    def periodic(self, step: int, motor_torques: Callable[[], np.ndarray] | None) -> None:
        """Drive status frames whose period came due by ``step`` (``motor_torques`` gives
        the actual torques for the status frames)."""
        tm = self.timing
        if step >= self._next_status:
            torques = motor_torques() if motor_torques is not None else np.zeros(N)
            for i in range(N):
                self._status(i, float(torques[i]))
            self._next_status = (step // tm.status_period_steps + 1) * tm.status_period_steps

    # -- SYNC ----------------------------------------------------------------------------
    def set_faults(self, faults: FaultState) -> None:
        self.faults = faults

    def sync_seen(self, cycle: int) -> None:
        """Every node saw SYNC ``cycle`` (0..255): the drives report it in their status."""
        self._last_cycle = cycle
        for d in self.drives:
            d.last_cycle = cycle

    def sensor_readings(self, counts: np.ndarray,
                        tensions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """What the encoders and tension sensors read at this SYNC: the plant's readings with
        the reading faults applied (stuck-encoder, encoder-jump, tension-dead, tension-bias),
        for the frame map's frames and the CANopen objects alike. Call once per SYNC (a
        stuck encoder holds the counts of the first SYNC of its fault)."""
        f = self.faults
        stuck = self._stuck
        if f is not NO_FAULTS or any(h is not None for h in stuck):
            c_out = self._counts_read
            t_out = self._tensions_read
            c_out[:] = counts
            t_out[:] = tensions
            for i in range(N):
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

    def answer_sync(self, cycle: int, counts: np.ndarray, tensions: np.ndarray) -> None:
        """The frame map's encoder and tension frames answering SYNC ``cycle`` (0..255),
        with the readings of this instant (`sensor_readings`) and the frame faults applied;
        none of a device that sends its TPDO instead (`pdo_encoder`, `pdo_tension`)."""
        if not self.frame_map_sync:
            return
        f = self.faults
        codec = self.codec
        for i in range(N):
            if self.pdo_encoder[i]:
                continue
            c = int(counts[i])
            c = min(self._enc_hi, max(self._enc_lo, c))
            if f.corrupt[i]:
                msg = self._corrupt_encoder(i, c, cycle)
            else:
                msg = codec.encoder(i, c, cycle)
            self._sensor(msg, i)
        for i in range(N):
            if self.pdo_tension[i]:
                continue
            t = float(tensions[i])
            status = cia402.STATUS_OK
            if not self._ten_lo <= t <= self._ten_hi:
                t = min(self._ten_hi, max(self._ten_lo, t))
                status = cia402.STATUS_WARNING
            if f.corrupt[i]:
                msg = self._corrupt_tension(i, t, cycle)
            else:
                msg = codec.tension(i, t, cycle, status)
            self._sensor(msg, i)

    def _sensor(self, msg: can.Message, i: int) -> None:
        """A sensor frame, held back one SYNC while winch i's frames are delayed."""
        q = self._delayed[i]
        if self.faults.delay[i]:
            q.append(msg)
            self.stats["delayed"] += 1
            # only the previous cycle's frame-map sensor frames wait
            if len(q) > (not self.pdo_encoder[i]) + (not self.pdo_tension[i]):
                self._emit(q.popleft(), i)
            return
        while q:
            self._emit(q.popleft(), i)
        self._emit(msg, i)

    def _corrupt_encoder(self, i: int, counts: int, cycle: int) -> can.Message:
        self.stats["corrupted"] += 1
        fid = self.frame_map.encoder_ids[i]
        if cycle % 2 == 0:   # wrong length: one byte short
            data = self._enc_struct.pack(counts, cycle, 0)[:-1]
        else:                # a raw count outside the DBC range
            data = self._enc_struct.pack(self._enc_bad_raw, cycle, 0)
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                           is_fd=self.codec.fd, bitrate_switch=self.codec.fd)

    def _corrupt_tension(self, i: int, tension: float, cycle: int) -> can.Message:
        self.stats["corrupted"] += 1
        fid = self.frame_map.tension_ids[i]
        raw = round(tension / self.frame_map.signal(FrameKind.TENSION, "Tension").scale)
        if cycle % 2 == 0:
            data = self._ten_struct.pack(raw, cycle, 0)[:-1]
        else:
            data = self._ten_struct.pack(self._ten_bad_raw, cycle, 0)
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                           is_fd=self.codec.fd, bitrate_switch=self.codec.fd)

    def states(self) -> tuple[int, ...]:
        return tuple(int(d.state) for d in self.drives)

