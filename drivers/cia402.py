"""CiA 402 drive states and controlword bits, CiA 301 NMT states and EMCY codes (the numbers
match the value tables of the DBC `cdrpr can-map --write-dbc` writes).

The controlword travels as one byte (bits 0-7 of the CiA 402 controlword). Quick stop is
active low, exactly as in CiA 402: bit 2 = 1 means "no quick stop"; clearing it requests one.
Bits 4-6 are mode specific in CiA 402 and unused in torque mode: they must be 0.
"""

from __future__ import annotations

import enum


class DriveState(enum.IntEnum):
    """CiA 402 power drive states (decoded from the statusword 0x6041)."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class NmtState(enum.IntEnum):
    """CiA 301 NMT states (HEARTBEAT.NmtState)."""

    BOOT_UP = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


# Controlword bits.
CW_SWITCH_ON = 0x01
CW_ENABLE_VOLTAGE = 0x02
CW_QUICK_STOP = 0x04        # active low: 1 = run, 0 = quick stop requested
CW_ENABLE_OPERATION = 0x08
CW_FAULT_RESET = 0x80
CW_RESERVED = 0x70          # must be 0
CW_VALID = CW_SWITCH_ON | CW_ENABLE_VOLTAGE | CW_QUICK_STOP | CW_ENABLE_OPERATION | CW_FAULT_RESET

# CiA 402 device-control commands (controlword values; "x" bits set to 0).
SHUTDOWN = CW_ENABLE_VOLTAGE | CW_QUICK_STOP                            # 0x06
SWITCH_ON = CW_SWITCH_ON | CW_ENABLE_VOLTAGE | CW_QUICK_STOP            # 0x07
ENABLE_OPERATION = SWITCH_ON | CW_ENABLE_OPERATION                      # 0x0F
DISABLE_OPERATION = SWITCH_ON                                           # 0x07
DISABLE_VOLTAGE = 0x00
QUICK_STOP = CW_ENABLE_VOLTAGE                                          # 0x02
FAULT_RESET = CW_FAULT_RESET                                            # 0x80


def is_enable_operation(control: int) -> bool:
    """True when ``control`` is the "enable operation" command (bits 0-3 set, no reset)."""
    return (control & 0x8F) == ENABLE_OPERATION


def command_towards_enabled(state: int) -> int:
    """The controlword that moves a drive in ``state`` one step towards OPERATION_ENABLED
    (CiA 402 transitions 2, 3, 4; a fault is reset with a FAULT_RESET edge first — send
    DISABLE_VOLTAGE for a cycle between two resets)."""
    if state == DriveState.FAULT:
        return FAULT_RESET
    if state in (DriveState.SWITCH_ON_DISABLED, DriveState.NOT_READY_TO_SWITCH_ON,
                 DriveState.QUICK_STOP_ACTIVE, DriveState.FAULT_REACTION_ACTIVE):
        return SHUTDOWN if state == DriveState.SWITCH_ON_DISABLED else DISABLE_VOLTAGE
    if state == DriveState.READY_TO_SWITCH_ON:
        return SWITCH_ON
    return ENABLE_OPERATION


# The statusword of each state: the CiA 402 pattern (bits 0-3, 5, 6; masks 0x4F / 0x6F in
# docs/can.md), bit 4 "voltage enabled" while the power stage has voltage, bit 9 "remote"
# (the drive follows the controlword).
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200
_STATUSWORD = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000,
    DriveState.SWITCH_ON_DISABLED: 0x0040,
    DriveState.READY_TO_SWITCH_ON: 0x0021,
    DriveState.SWITCHED_ON: 0x0023 | SW_VOLTAGE_ENABLED,
    DriveState.OPERATION_ENABLED: 0x0027 | SW_VOLTAGE_ENABLED,
    DriveState.QUICK_STOP_ACTIVE: 0x0007 | SW_VOLTAGE_ENABLED,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F | SW_VOLTAGE_ENABLED,
    DriveState.FAULT: 0x0008,
}


def statusword(state: int) -> int:
    """The CiA 402 statusword (0x6041) a drive in ``state`` reports."""
    return _STATUSWORD[DriveState(state)] | SW_REMOTE


# Decoding a statusword: CiA 402's (mask, value) patterns, the first that matches names the
# state (design notes, "CiA 402 statusword masks"); a word matching none is no state.
_STATE_PATTERNS = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)
NO_STATE = -1


def state_name(state: int) -> str:
    """A drive state value's name for a message ("ready_to_switch_on"; "never heard" for none
    yet)."""
    return "never heard" if state < 0 else DriveState(state).name.lower()


def state_of_statusword(word: int) -> int:
    """The `DriveState` value a CiA 402 statusword (0x6041) reports, `NO_STATE` if its bits
    0-3, 5, 6 match no state's pattern."""
    for mask, value, state in _STATE_PATTERNS:
        if word & mask == value:
            return int(state)
    return NO_STATE


#: `state_of_statusword` for every value of the low 7 bits (the bits the masks look at):
#: the decoder's table, ``STATE_OF_LOW_BITS[word & 0x7F]``.
STATE_OF_LOW_BITS = tuple(state_of_statusword(b) for b in range(0x80))


# CiA 301 / 402 error codes the value tables name (EMCY.ErrorCode, 0x603F error code).
ERROR_NONE = 0x0000
ERROR_GENERIC = 0x1000
ERROR_OVERCURRENT = 0x2310
ERROR_OVERVOLTAGE = 0x3210
ERROR_UNDERVOLTAGE = 0x3220
ERROR_OVERTEMPERATURE = 0x4210
ERROR_HARDWARE = 0x5000
ERROR_SOFTWARE = 0x6000
ERROR_SENSOR = 0x7300
ERROR_COMMUNICATION = 0x8100
ERROR_HEARTBEAT_TIMEOUT = 0x8130
ERROR_COMMAND_TIMEOUT = 0x8250
ERROR_VELOCITY_LIMIT = 0x8400
ERROR_CABLE_SLACK = 0xFF00
