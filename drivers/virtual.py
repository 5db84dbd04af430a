"""python-can's virtual bus without the deep copy per frame.

`can.interfaces.virtual.VirtualBus.send` deep-copies every message for every receiver
(~14 µs of a ~23 µs send + receive here), which dominates an in-process lockstep run. This
subclass makes a shallow copy instead: a `can.Message`'s payload is a fresh ``bytearray`` per
frame built by our codecs and never mutated after sending, so sharing it is safe; timestamp,
channel and direction are still per receiver. It joins the same channels as python-can's own
virtual buses, so the two interoperate on one channel.
"""

from __future__ import annotations

import copy
import queue
import time

import can
from can.interfaces.virtual import VirtualBus


class FastVirtualBus(VirtualBus):
    """A python-can virtual bus whose `send` copies frames shallowly (see module docstring)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            msg_copy = copy.copy(msg)
            msg_copy.timestamp = timestamp
            msg_copy.channel = self.channel_id
            msg_copy.is_rx = bus_queue is not self.queue
            try:
                bus_queue.put(msg_copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
