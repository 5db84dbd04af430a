"""The drives' lifecycle, the hardware's (ros2_control's activate / deactivate / error for the
drives): which CiA 402 controlword each drive gets in a cycle, from the set's lifecycle state
and the statusword of this cycle's snapshot. The loop and the supervisor know no controlword:
they ask (`enable`, `disable`, `isolate`) and read the view (`state`, `all_enabled`,
`none_enabled`, `first_not_enabled`).

States of the set of drives:

- DISABLED: no drive asked on. Before any enabling every drive gets "shutdown" (0x06: to
  ready to switch on, no torque); after a disable, "disable operation" (0x07).
- ENABLING: each `enable` asks one step of the walk for the next `words` (the cycle's write):
  every drive's controlword one CiA 402 step from the state it reports towards operation
  enabled (`cia402.command_towards_enabled`: fault reset, shutdown, switch on, enable
  operation). Enabling takes as many cycles as the drives take; the loop owns time, so a
  cycle that does not ask (a start-up given up) leaves every word where it is: no drive is
  walked further during a stop. Every drive in operation enabled: ENABLED.
- ENABLED: every drive "enable operation" (0x0F).
- ERROR: a drive in FAULT while ENABLED. The words stay: the healthy drives remain enabled
  (a hold needs them); the supervisor, told by the safety monitor, decides what follows.
- DISABLING: every drive "disable operation" until none reports operation enabled: DISABLED.

A drive isolated (its cable found broken) gets "disable operation" from then on, whatever the
state. `all_enabled`, `none_enabled` and `first_not_enabled` read this cycle's snapshot; the
state moves on in `words`, once a cycle.
"""

from __future__ import annotations

import enum
from typing import Any

import numpy as np
from cdrpr.drivers import cia402

_ENABLED = int(cia402.DriveState.OPERATION_ENABLED)
_FAULT = int(cia402.DriveState.FAULT)


class LifecycleState(enum.IntEnum):
    """The drives' lifecycle state (module docstring)."""

    DISABLED = 0
    ENABLING = 1
    ENABLED = 2
    ERROR = 3
    DISABLING = 4


# looked up once: `words` runs every cycle (an enum member's class lookup costs ~0.15 µs)
_S_DISABLED, _S_ENABLING, _S_ENABLED, _S_ERROR, _S_DISABLING = LifecycleState


class DriveLifecycle:
    """The lifecycle of ``snapshot``'s drives (its ``drive_states``, CiA 402 values)."""

    def __init__(self, snapshot: Any, n_drives: int) -> None:
        self._snap = snapshot
        self.state = _S_DISABLED
        self._words = [cia402.SHUTDOWN] * n_drives   # this cycle's, what `words` returns
        self._isolated = [False] * n_drives
        self._step = False

    # -- requests (non-blocking: the work is done in the cycle's `words`) ------------------
    def enable(self) -> None:
        """One step of enabling in this cycle's write (ENABLED: nothing to do)."""
        if self.state != _S_ENABLED:
            self.state = _S_ENABLING
            self._step = True

    def disable(self) -> None:
        """Every drive "disable operation" from this cycle's write on."""
        self._words[:] = [cia402.DISABLE_OPERATION] * len(self._words)
        self._step = False
        self.state = _S_DISABLED if self.none_enabled else _S_DISABLING

    def isolate(self, active: np.ndarray) -> None:
        """The drives not ``active`` (a broken cable's) "disable operation" from now on."""
        for i, on in enumerate(active.tolist()):
            if not on:
                self._isolated[i] = True
                self._words[i] = cia402.DISABLE_OPERATION

    # -- the view ------------------------------------------------------------------------
    @property
    def all_enabled(self) -> bool:
        """Every drive reports operation enabled in this cycle's snapshot."""
        return bool(np.all(self._snap.drive_states == _ENABLED))

    @property
    def none_enabled(self) -> bool:
        """No drive reports operation enabled in this cycle's snapshot."""
        return not bool(np.any(self._snap.drive_states == _ENABLED))

    def first_not_enabled(self) -> tuple[int, str] | None:
        """(drive number from 1, its CiA 402 state's name) of the first drive not in operation
        enabled in this cycle's snapshot; None if all are."""
        states = self._snap.drive_states
        stuck = np.flatnonzero(states != _ENABLED)
        if stuck.size == 0:
            return None
        i = int(stuck[0])
        return i + 1, cia402.state_name(int(states[i]))

    # -- the cycle -----------------------------------------------------------------------
    def words(self) -> list[int]:
        """This cycle's controlword of every drive (the hardware's write; the list is the
        lifecycle's own, not to be changed): the state's step on this cycle's snapshot, then
        the state moved on (module docstring)."""
        st = self.state
        if st is _S_ENABLED:
            if _FAULT in self._snap.drive_states.tolist():
                self.state = _S_ERROR
        elif st is _S_ENABLING:
            if self._step:
                self._step = False
                cw, isolated = self._words, self._isolated
                for i, s in enumerate(self._snap.drive_states.tolist()):
                    if not isolated[i]:
                        cw[i] = cia402.command_towards_enabled(s)
            if self.all_enabled:
                self.state = _S_ENABLED
        elif st is _S_DISABLING and self.none_enabled:
            self.state = _S_DISABLED
        return self._words
