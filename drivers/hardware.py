"""The hardware boundary: what the loop calls, as ros2_control's SystemInterface (read, write,
a lifecycle). The loop knows no frame: the rig's CANopen network and the emulated prototype are
the same implementation, drivers/canopen_hardware.py, and differ by configuration only.

One cycle is ``read(k, deadline_ns)`` (SYNC k, this cycle's frames into ``snapshot``), the
controller's work on ``snapshot``, then ``write(k, torques_nm)``. Before the loop
``configure()`` (commissioning where the bus needs it) and ``activate()`` (the network up); after
it, or on the way out of a fault, ``deactivate(k)`` (every drive: torque 0, disable operation).

The drives' lifecycle is the hardware's too (drivers/drive_lifecycle.py): the loop asks
``enable_drives()`` (one step of CiA 402 enabling in this cycle's write: ask every cycle until
``drives.all_enabled``), ``disable_drives()``, ``isolate_drives(active)``, and reads the view
``drives`` (``state``, ``all_enabled``, ``none_enabled``, ``first_not_enabled()``); each
drive's controlword in ``write`` comes from that state and the statusword of this cycle's
snapshot. A request does one cycle's work and never blocks: the loop owns time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np


class HardwareError(Exception):
    """The hardware cannot be brought up: the message names the node and the object."""


class Snapshot(Protocol):
    """This cycle's readings, under the names of `drivers.pdo_receiver.PdoReceiver` (m is the
    robot's cable count): ``lengths`` (m,) metres, ``tensions`` (m,) N, ``encoder_fresh``,
    ``tension_fresh`` (m,) bool, ``encoder_age``, ``tension_age``, ``sensor_age`` (cycles since
    a fresh frame), ``drive_states`` (m,) `cia402.DriveState` values, ``drive_errors`` (m,),
    ``complete_ns`` (perf_counter_ns when the cycle's sensor frames were all in, 0: not),
    ``emcy_count`` and ``emcy_events`` (the latest last; ``node_id``, ``error_code``),
    ``heartbeat_nodes`` (node ids, the order of the heartbeat arrays), ``heartbeat_seen``,
    ``heartbeat_boots``, ``stats`` (``to_dict()``)."""

    lengths: np.ndarray
    tensions: np.ndarray
    encoder_fresh: np.ndarray
    tension_fresh: np.ndarray
    encoder_age: np.ndarray
    tension_age: np.ndarray
    sensor_age: np.ndarray
    drive_states: np.ndarray
    drive_errors: np.ndarray
    complete_ns: int
    emcy_count: int
    emcy_events: Sequence[Any]
    heartbeat_nodes: tuple[int, ...]
    heartbeat_seen: np.ndarray
    heartbeat_boots: np.ndarray
    stats: Any

    def start_cycle(self, cycle: int) -> None: ...

    def complete(self) -> bool: ...

    def encoders_complete(self) -> bool: ...


    def missing(self) -> tuple[list[int], list[int]]: ...


class DrivesView(Protocol):
    """The drives' lifecycle as the loop reads it (`drivers.drive_lifecycle.DriveLifecycle`)."""

    #: `drivers.drive_lifecycle.LifecycleState`: disabled, enabling, enabled, error, disabling
    state: int

    @property
    def all_enabled(self) -> bool:
        """Every drive in operation enabled in this cycle's snapshot."""

    @property
    def none_enabled(self) -> bool:
        """No drive in operation enabled in this cycle's snapshot."""

    def first_not_enabled(self) -> tuple[int, str] | None:
        """(drive number from 1, its CiA 402 state's name) of the first drive not enabled."""


class Hardware(Protocol):
    """The robot's devices as the loop sees them (module docstring)."""

    snapshot: Snapshot
    drives: DrivesView
    #: node id → name ("DRIVE_3", "drive 3", ...) of every node the controller waits for
    node_names: dict[int, str]

    def configure(self) -> None:
        """Before the loop: commissioning where the bus needs it; `HardwareError` names the
        node and the object that is not as configured."""

    def activate(self) -> None:
        """Before the loop: start the network (the cyclic path ready)."""

    def read(self, k: int, deadline_ns: int) -> int:
        """Send SYNC ``k``, receive this cycle's frames until ``deadline_ns``
        (perf_counter_ns) into ``snapshot``; returns the ns spent decoding."""

    def enable_drives(self) -> None:
        """One step of enabling every drive in this cycle's `write` (non-blocking)."""

    def disable_drives(self) -> None:
        """Every drive "disable operation" from this cycle's `write` on."""

    def isolate_drives(self, active: np.ndarray) -> None:
        """The drives not ``active`` (a broken cable's) "disable operation" from now on."""

    def write(self, k: int, torques_nm: np.ndarray) -> None:
        """One batched send of every drive's command for cycle ``k``: torque in N·m at the
        drum shaft and the controlword of the drives' lifecycle; refuses (`EncodeError`) a
        torque outside a drive's window."""

    def deactivate(self, k: int) -> None:
        """Every drive: torque 0, disable operation (once: the way out)."""
