"""`Hardware` over the project's frame map (config/cdrpr.dbc): a python-can bus, the `Codec`,
the `CycleReceiver` as the snapshot, and one batched write of the drive commands per cycle
(drivers/batch.py). What `cdrpr run` drives against the emulator (lockstep and wall clock) and
`cdrpr bench loop` measures.

The frame map needs no commissioning (its devices send on SYNC from power-up): `configure`
checks that the receiver and the codec describe the same drives. `activate` binds the sender and
the reader to ``bus`` as it is then — a run may wrap the bus after building the hardware (the
lockstep barrier, a recorder, a tap in a test).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.batch import raw_batch_sender
from cdrpr.drivers.codec import Codec
from cdrpr.drivers.hardware import HardwareError
from cdrpr.drivers.receiver import CycleReceiver
from cdrpr.drivers.remote_reader import frame_source


class FrameHardware:
    """The frame map's devices on ``bus`` (module docstring)."""

    def __init__(self, bus: Any, codec: Codec, receiver: CycleReceiver) -> None:
        self.bus = bus
        self.codec = codec
        self.snapshot = receiver
        fm = codec.frame_map
        self.node_names = {n: name for n, name in fm.node_names.items()
                           if n != fm.controller_node_id and n in receiver.heartbeat_nodes}
        self._cmd_ids = fm.drive_cmd_ids
        self._sync_id = (fm.sync_id,)
        self._datas: list[bytes] = []
        self.activate()

    def configure(self) -> None:
        n = len(self._cmd_ids)
        if n != self.snapshot.drive_states.shape[0]:
            raise HardwareError(f"frame map: {n} drive command frames for "
                                f"{self.snapshot.drive_states.shape[0]} drives")

    def activate(self) -> None:
        self._send_raw = raw_batch_sender(self.bus, self.codec.message)  # one write on a
        self._source = frame_source(self.bus)                             # bridge client

    def read(self, k: int, deadline_ns: int) -> int:
        rec = self.snapshot
        rec.start_cycle(k)
        self._send_raw(self._sync_id, (self.codec.sync_data(k & 0xFF),))
        return rec.receive(self._source, deadline_ns)

    def write(self, k: int, torques_nm: np.ndarray, controlwords: np.ndarray) -> None:
        encode = self.codec.drive_command_data
        cycle = k & 0xFF
        datas = self._datas
        datas.clear()
        for i, (torque, cw) in enumerate(zip(torques_nm.tolist(), controlwords.tolist(),
                                             strict=True)):
            datas.append(encode(i, torque, cw, cycle))
        self._send_raw(self._cmd_ids, datas)   # one write on a bridge client, else a send each

    def deactivate(self, k: int) -> None:
        for i in range(len(self._cmd_ids)):
            self.bus.send(self.codec.drive_command(i, 0.0, cia402.DISABLE_OPERATION, k & 0xFF))
