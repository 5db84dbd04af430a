"""The emulated winch drive: the CiA 402 power drive state machine in cyclic synchronous torque
mode (CiA 402-2 §7.2 transitions 2-16), on the emulator's physics step clock.

The drive's CANopen side (statusword 0x6041, controlword 0x6040, target torque 0x6071, error
code 0x603F) is `sim.canopen_slave`; the EMCY and command timeout are `sim.devices`.
"""

from __future__ import annotations

from cdrpr.drivers import cia402
from cdrpr.drivers.cia402 import DriveState

ERR_REG_GENERIC = 0x01
ERR_REG_COMMUNICATION = 0x10

_S = DriveState
_POWERED = frozenset({_S.READY_TO_SWITCH_ON, _S.SWITCHED_ON, _S.OPERATION_ENABLED,
                      _S.QUICK_STOP_ACTIVE})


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
        self.commands = 0          # commands received (RPDOs, SDO writes)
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
        """A controlword (its low byte) and a target torque (N·m) at physics step ``step``."""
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

    def fault(self, error_code: int, register: int = ERR_REG_GENERIC) -> None:
        """Fault reaction: the power stage goes off, the state is FAULT until a reset."""
        self.error_code = error_code
        self.error_register = register
        self.target = 0.0
        self.hold = 0.0
        self.state = _S.FAULT
