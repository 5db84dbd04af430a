"""Lockstep receive barrier: the controller's bus in a lockstep run waits until the emulator
has answered the SYNC it sent, then hands over what is queued and no more.

Without it, a lockstep controller waits for missing sensor frames up to
``loop.lockstep_timeout_s`` (2 s) every cycle a device is silent: a bus-silence run then
takes minutes of wall time, and a shorter timeout would make the verdict depend on machine
load. With it, a frame the emulator did not send by the time it answered SYNC k is missing
from cycle k exactly as a frame past the deadline is on the wall clock — deterministic,
and as fast as the emulator computes.

The emulator answers SYNC k (`Emulator.wait_for_cycle`) only after every frame of that
cycle went out, and python-can's virtual bus queues a sent frame on the receiving bus
before ``send`` returns, so "answered" means "all frames are in the controller's queue".
`attach` swaps the emulator (a restarted one counts its SYNCs afresh).

A delay fault's TPDOs of SYNC k go out when the emulator takes the controller's first
command after its window closed (`Emulator.late_pending`): the first read after the
controller wrote waits for them, so they are queued — late, before SYNC k+1 — exactly
when the controller drains before its next SYNC.
"""

from __future__ import annotations

from typing import Any

import can


class LockstepBarrierBus:
    """Wraps the controller's ``bus`` (a python-can bus, or a wrapper with send/recv)."""

    def __init__(self, bus: Any, emulator: Any, sync_id: int = 0x080) -> None:
        self._bus = bus
        self._sync_id = sync_id
        self._emu = emulator
        self._first: int | None = None     # un-wrapped cycle of the first SYNC it will see
        self._sent = 0                     # SYNCs sent since attach
        self._done = 0                     # SYNCs known to be answered
        self._wrote = False                # a frame sent since the last SYNC's answer
        self._late_taken = False           # this cycle's late frames waited for

    def attach(self, emulator: Any) -> None:
        """From the next SYNC on, wait for ``emulator`` instead."""
        self._emu = emulator
        self._first = None
        self._sent = self._done = 0
        self._wrote = self._late_taken = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self._sync_id and not msg.is_extended_id:
            if self._first is None:
                self._first = self._emu.first_cycle(msg.data[0]) if len(msg.data) else 0
            self._sent += 1
            self._wrote = self._late_taken = False
        elif self._sent and self._done == self._sent:
            self._wrote = True
        self._bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(0.0)
        if msg is not None or self._first is None:
            return msg if msg is not None else self._bus.recv(timeout)
        if self._done < self._sent:
            wait = 2.0 if timeout is None else max(0.0, timeout)
            try:
                answered = self._emu.wait_for_cycle(self._first + self._sent - 1, wait)
            except Exception:          # the emulator thread died: nothing more will come
                answered = False
            if answered:
                self._done = self._sent
            return self._bus.recv(0.0)
        if self._wrote and not self._late_taken:
            self._late_taken = True
            cycle = self._first + self._sent - 1
            if self._emu.late_pending(cycle) and self._emu.wait_late(cycle, 2.0):
                return self._bus.recv(0.0)
        return None

    @property
    def inner(self) -> Any:
        """The bus wrapped (the bus health looks under wrappers: drivers/bus_health.py)."""
        return self._bus

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)
