"""Heartbeat consumer (CiA 301 §7.2.8.3.2.2) on the master's side: the `canopen` library
records the last NMT state of a node but never says that a heartbeat stopped.

`HeartbeatConsumer` is a python-can `Listener`: attach it to a notifier (or call `feed`) and
it keeps, per watched node, the time of its last heartbeat (0x700 + id), its NMT state and
its boot-up count. `missing(now)` names every node whose last heartbeat — or, for a node never
heard, the start of watching — is older than the consumer time: the heartbeat event of CiA
301, found by the master instead of by each node's 0x1016.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable

import can

HEARTBEAT_BASE = 0x700
BOOT_UP = 0


class HeartbeatConsumer(can.Listener):
    """Watches the heartbeats of ``nodes``; a node is missing after ``consumer_s`` seconds
    without one. ``clock`` is the time base of `missing` (monotonic seconds)."""

    def __init__(self, nodes: Iterable[int], consumer_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not consumer_s > 0:
            raise ValueError(f"heartbeat consumer time must be > 0 s, got {consumer_s}")
        self.consumer_s = float(consumer_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._nodes = tuple(sorted(set(nodes)))
        self._since = clock()
        self._last: dict[int, float] = {}
        self._state: dict[int, int] = {}
        self._boots: dict[int, int] = dict.fromkeys(self._nodes, 0)

    def restart(self) -> None:
        """Start watching afresh now (after an NMT reset: old heartbeats no longer count)."""
        with self._lock:
            self._since = self._clock()
            self._last.clear()
            self._state.clear()
            self._boots = dict.fromkeys(self._nodes, 0)

    def on_message_received(self, msg: can.Message) -> None:
        self.feed(msg)

    def feed(self, msg: can.Message) -> None:
        """One received frame; anything but a watched node's 1-byte heartbeat is ignored."""
        node = msg.arbitration_id - HEARTBEAT_BASE
        if node not in self._boots or msg.is_extended_id or msg.is_remote_frame \
                or len(msg.data) != 1:
            return
        state = msg.data[0] & 0x7F
        with self._lock:
            self._last[node] = self._clock()
            self._state[node] = state
            if state == BOOT_UP:
                self._boots[node] += 1

    def missing(self, now: float | None = None) -> list[int]:
        """Nodes whose heartbeat is overdue: none within the consumer time."""
        t = self._clock() if now is None else now
        with self._lock:
            return [n for n in self._nodes
                    if t - self._last.get(n, self._since) > self.consumer_s]

    def heard_since(self, t: float, nodes: Iterable[int]) -> bool:
        """Every one of ``nodes`` sent a heartbeat after time ``t`` (the clock's)."""
        with self._lock:
            return all(self._last.get(n, -1.0) > t for n in nodes)

    def state(self, node: int) -> int | None:
        """The NMT state of the last heartbeat (None: never heard)."""
        with self._lock:
            return self._state.get(node)

    def boot_ups(self, node: int) -> int:
        """Boot-up messages seen from ``node`` since watching (re)started."""
        with self._lock:
            return self._boots[node]
