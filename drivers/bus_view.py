"""What a listener learns about a CANopen network from its traffic alone (``cdrpr listen``).

Every frame is sorted by CiA 301's pre-defined connection set (NMT 0x000, SYNC 0x080, EMCY
0x080 + id, TIME 0x100, TPDO1..4 0x180 / 0x280 / 0x380 / 0x480 + id, RPDO1..4 0x200 / 0x300 /
0x400 / 0x500 + id, SDO 0x580 / 0x600 + id, heartbeat 0x700 + id, LSS 0x7E4 / 0x7E5) and
held against the ``canopen`` section: which configured nodes were heard and in which NMT
state their heartbeat or boot-up put them, which PDO COB-IDs flow at what rate against the
configured ones, the SYNC rate and its jitter, EMCYs, nodes and ids the configuration does
not know, and the bus's error frames (`drivers.bus_health`). Nothing here sends.
"""

from __future__ import annotations

from typing import Any

import can
import numpy as np
from cdrpr.drivers.bus_health import BusHealth
from cdrpr.drivers.canopen_config import TT_EVENT, CanopenConfig, PdoConfig

NMT_STATES = {0: "boot-up", 4: "stopped", 5: "operational", 127: "pre-operational"}
_PDO_BASES = {0x180: "tpdo1", 0x200: "rpdo1", 0x280: "tpdo2", 0x300: "rpdo2",
              0x380: "tpdo3", 0x400: "rpdo3", 0x480: "tpdo4", 0x500: "rpdo4"}
_PDOS = frozenset(_PDO_BASES.values())


_FIXED_IDS = {0x000: "nmt", 0x080: "sync", 0x100: "time", 0x7E4: "lss", 0x7E5: "lss"}
_NODE_BASES = {**_PDO_BASES, 0x080: "emcy", 0x580: "sdo_response", 0x600: "sdo_request",
               0x700: "heartbeat"}


def cob_service(can_id: int) -> tuple[str, int | None]:
    """A standard id's CiA 301 service and node id (pre-defined connection set)."""
    if can_id in _FIXED_IDS:
        return _FIXED_IDS[can_id], None
    base, node = can_id & 0x780, can_id & 0x7F
    if node == 0 or base not in _NODE_BASES:
        return "unknown", None
    return _NODE_BASES[base], node


class _Flow:
    """Frames of one COB-ID: count, first and last time, the data lengths seen."""

    __slots__ = ("count", "first", "last", "lengths")

    def __init__(self, t: float) -> None:
        self.count = 0
        self.first = t
        self.last = t
        self.lengths: set[int] = set()

    def add(self, t: float, length: int) -> None:
        self.count += 1
        self.last = t
        self.lengths.add(length)

    def rate_hz(self) -> float | None:
        span = self.last - self.first
        return (self.count - 1) / span if self.count > 1 and span > 0 else None


def _r(x: float | None, nd: int = 2) -> float | None:
    return None if x is None else round(x, nd)


class BusView:
    """Feed it every received frame (`feed`); `report` says what the traffic showed."""

    def __init__(self, cfg: CanopenConfig, health: BusHealth) -> None:
        self.cfg = cfg
        self.health = health
        self.roles = {n: r.role for n, r in cfg.nodes()}
        self.configured_pdos: dict[int, tuple[int, str, PdoConfig]] = {
            p.cob_id(n): (n, r.role, p) for n, r in cfg.nodes() for p in r.pdos}
        self.frames = 0
        self.flows: dict[int, _Flow] = {}
        self.node_frames: dict[int, int] = {}
        self.nmt_state: dict[int, int] = {}
        self.boot_ups: dict[int, int] = {}
        self.heartbeats: dict[int, _Flow] = {}
        self.sync_times: list[float] = []
        self.sync_lengths: set[int] = set()
        self.sync_counters: list[int] = []
        self.emcy: dict[tuple[int, int, int], int] = {}
        self.nmt_commands: list[tuple[int, int]] = []
        self.sdo_frames = 0
        self.extended = 0
        self.remote = 0

    def feed(self, msg: can.Message, now: float) -> None:
        """One received frame; ``now`` stands in for a missing timestamp."""
        if msg.is_error_frame:
            self.health.on_error_frame(msg)
            return
        self.frames += 1
        t = msg.timestamp or now
        if msg.is_extended_id:
            self.extended += 1
            return
        if msg.is_remote_frame:
            self.remote += 1
        cid, data = msg.arbitration_id, bytes(msg.data)
        service, node = cob_service(cid)
        flow = self.flows.get(cid)
        if flow is None:
            flow = self.flows[cid] = _Flow(t)
        flow.add(t, len(data))
        if node is not None:
            self.node_frames[node] = self.node_frames.get(node, 0) + 1
        if service == "sync":
            self.sync_times.append(t)
            self.sync_lengths.add(len(data))
            if len(data) == 1:
                self.sync_counters.append(data[0])
        elif service == "heartbeat" and len(data) == 1 and node is not None:
            state = data[0] & 0x7F
            self.nmt_state[node] = state
            if state == 0:
                self.boot_ups[node] = self.boot_ups.get(node, 0) + 1
            hb = self.heartbeats.get(node)
            if hb is None:
                hb = self.heartbeats[node] = _Flow(t)
            hb.add(t, 1)
        elif service == "emcy" and len(data) >= 3 and node is not None:
            key = (node, int.from_bytes(data[:2], "little"), data[2])
            self.emcy[key] = self.emcy.get(key, 0) + 1
        elif service == "nmt" and len(data) == 2:
            self.nmt_commands.append((data[0], data[1]))
        elif service.startswith("sdo"):
            self.sdo_frames += 1

    # -- the report --------------------------------------------------------------------
    def _sync(self) -> dict[str, Any]:
        t = np.asarray(self.sync_times)
        out: dict[str, Any] = {"frames": len(t), "bytes": sorted(self.sync_lengths),
                               "counter": bool(self.sync_counters),
                               "configured_period_ms": self.cfg.sync_period_us / 1000.0}
        if len(t) < 3:
            return {**out, "rate_hz": None, "period_ms_median": None, "jitter_ms_p99": None,
                    "jitter_ms_max": None}
        dt = np.diff(t) * 1e3
        med = float(np.median(dt))
        dev = np.abs(dt - med)
        out.update(rate_hz=_r((len(t) - 1) / (t[-1] - t[0]), 1),
                   period_ms_median=_r(med, 3), jitter_ms_p99=_r(float(np.percentile(dev, 99)), 3),
                   jitter_ms_max=_r(float(dev.max()), 3))
        if self.sync_counters:
            c = np.asarray(self.sync_counters)
            over = self.cfg.sync_counter_overflow
            # CiA 301: the counter runs 1..overflow, after `overflow` comes 1; a counter the
            # config does not know (0x1019 = 0) is taken as wrapping at 256
            nxt = np.where(c[:-1] >= over, 1, c[:-1] + 1) if over else (c[:-1] + 1) & 0xFF
            out["counter_gaps"] = int((c[1:] != nxt).sum())
        return out

    def _pdo(self, cid: int, flow: _Flow, sync_hz: float | None) -> dict[str, Any]:
        service, node = cob_service(cid)
        conf = self.configured_pdos.get(cid)
        row: dict[str, Any] = {"cob_id": f"0x{cid:03X}", "pdo": service, "node_id": node,
                               "role": self.roles.get(node or -1), "frames": flow.count,
                               "rate_hz": _r(flow.rate_hz(), 1), "bytes": sorted(flow.lengths),
                               "configured": conf is not None}
        if conf is not None:
            pdo = conf[2]
            row["expected_bytes"] = pdo.length
            row["transmission"] = pdo.transmission
            if pdo.transmission in TT_EVENT:
                row["expected_hz"] = None
                row["max_hz"] = _r(1000.0 / pdo.inhibit_ms, 1) if pdo.inhibit_ms else None
            else:
                row["expected_hz"] = _r(sync_hz / pdo.transmission, 1) if sync_hz else None
            if flow.lengths != {pdo.length}:
                row["problem"] = (f"{sorted(flow.lengths)} bytes, the configured mapping has "
                                  f"{pdo.length}")
        return row

    def _node(self, n: int, role: str, seconds: float) -> dict[str, Any]:
        state = self.nmt_state.get(n)
        hb = self.heartbeats.get(n)
        frames = self.node_frames.get(n, 0)
        row: dict[str, Any] = {"node_id": n, "role": role, "seen": frames > 0,
                               "frames": frames, "nmt_state": state,
                               "nmt_state_name": NMT_STATES.get(state, "unknown")
                               if state is not None else None,
                               "boot_ups": self.boot_ups.get(n, 0),
                               "heartbeat_hz": _r(hb.rate_hz(), 1) if hb else None,
                               "problem": None}
        if not frames:
            row["problem"] = f"silent for {seconds:.1f} s (absent: node id, bit rate, power)"
        elif hb is None:
            row["problem"] = "heard, but no heartbeat (0x1017 = 0?)"
        return row

    def report(self, seconds: float) -> dict[str, Any]:
        configured = self.cfg.nodes()
        nodes = [self._node(n, r.role, seconds) for n, r in configured]
        sync = self._sync()
        pdos = [self._pdo(cid, f, sync["rate_hz"]) for cid, f in sorted(self.flows.items())
                if cob_service(cid)[0] in _PDOS]
        master = self.cfg.controller_node_id
        unknown_nodes = sorted(n for n in self.node_frames if n not in self.roles and n != master)
        hb = self.heartbeats.get(master)
        unknown_ids = [{"id": f"0x{cid:03X}", "frames": f.count}
                       for cid, f in sorted(self.flows.items())
                       if cob_service(cid)[0] == "unknown"]
        silent = [r["node_id"] for r in nodes if not r["seen"]]
        return {
            "ok": not silent, "seconds": round(seconds, 3), "frames": self.frames,
            "silent": silent,
            "nodes": nodes,
            "controller": {"node_id": master, "heard": master in self.node_frames,
                           "heartbeat_hz": _r(hb.rate_hz(), 1) if hb else None},
            "unknown_nodes": unknown_nodes,
            "unknown_ids": unknown_ids,
            "extended_frames": self.extended,
            "remote_frames": self.remote,
            "pdos": pdos,
            "missing_pdos": [f"0x{cid:03X}" for cid in sorted(self.configured_pdos)
                             if cid not in self.flows],
            "sync": sync,
            "emcy": [{"node_id": n, "error_code": f"0x{code:04X}", "register": f"0x{reg:02X}",
                      "count": c} for (n, code, reg), c in sorted(self.emcy.items())],
            "nmt_commands": [{"command": f"0x{c:02X}", "node_id": n}
                             for c, n in self.nmt_commands[:32]],
            "sdo_frames": self.sdo_frames,
            "bus": self.health.to_dict(),
        }
