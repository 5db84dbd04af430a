"""Emulator: wall-clock real-time factor and headroom at 2 kHz physics / 200 Hz SYNC, lockstep
cycles/s, per-period physics cost (median, p99) against the plant alone in the same run.

Three measurements in one process (the shipped prototype unless ``--config``):

- ``plant`` (baseline): `Plant.step` of one control period (physics_rate / rate steps) with
  the holding torques, no bus.
- ``lockstep``: the emulated network commissioned first (`drivers.commission`, the
  configured PDO set), every node started, the emulator thread on a virtual bus and a
  `PdoClient` in the main thread as fast as the answers come (SYNC with its counter, the 2m
  sensor TPDOs, the m drive RPDOs): cycles/s.
- ``wall``: the same with the emulator in real time, the client in the main thread sending
  SYNC on absolute 200 Hz deadlines. Real-time factor = emulator time / wall time since the first
  SYNC (1.0 when it keeps up); CPU share = the emulator thread's CPU time / wall time;
  headroom = 1 / CPU share (how many times faster than real time the emulator's own work
  could go on one core); max lag = the latest a physics deadline was served; SYNC → 16th
  frame latency as the client sees it.

With ``--bridge`` also two processes: ``cdrpr emulate`` as its own process and the client
here, connected by ``emulate --serve`` (one TCP hop), the relay bridge, or python-can-remote's
server (`sim.bridge`) — lockstep
cycles/s, and at the wall clock the share of cycles whose 2m sensor TPDOs arrive within
half a period (the controller's default receive window) with the SYNC → last sensor frame latency.

Both threads share one interpreter (the GIL): latencies and lags include waiting for the
client's share of the interpreter, a pessimistic bound for the emulator as its own process
(``cdrpr emulate``). The machine's other load is not controlled: run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.commission import commission
from cdrpr.sim.bus_client import PdoClient
from cdrpr.sim.emulator import Emulator
from cdrpr.sim.plant import Plant
from cdrpr.tools import jsonout
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.numbers import COUNT, RATE_HZ, SECONDS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="config file (default: the shipped prototype)")
    p.add_argument("--rate", type=RATE_HZ, default=200.0, help="SYNC rate (Hz, default 200)")
    p.add_argument("--wall-seconds", type=SECONDS, default=5.0,
                   help="wall-clock run length (s, default 5)")
    p.add_argument("--lockstep-cycles", type=COUNT, default=1000,
                   help="lockstep cycles (default 1000)")
    p.add_argument("--plant-periods", type=COUNT, default=1000,
                   help="control periods of the plant-alone baseline (default 1000)")
    p.add_argument("--bridge", action="store_true",
                   help="also measure two processes over the loopback bridge")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _pct(ns: np.ndarray) -> dict[str, float]:
    us = np.asarray(ns, dtype=float) * 1e-3
    if us.size == 0:
        return {"median_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max())}


def _plant_alone(cfg: object, rate: float, periods: int) -> dict[str, float]:
    plant = Plant(cfg.robot, cfg.emulator, seed=0)  # type: ignore[attr-defined]
    n = cfg.emulator.steps_per_cycle(rate)  # type: ignore[attr-defined]
    torques = plant.static_torques()
    enabled = np.ones(len(torques), dtype=bool)
    costs = np.empty(periods, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(periods):
        plant.set_drive_inputs(torques, enabled)
        t0 = clock()
        plant.step(n)
        costs[k] = clock() - t0
    out = _pct(costs)
    out["rtf"] = (1.0 / rate) / (costs.mean() * 1e-9)
    return out


def _pair(cfg: object, lockstep: bool, rate: float) -> tuple[Emulator, list[can.BusABC]]:
    channel = f"bench-{uuid.uuid4().hex}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    emu = Emulator.from_config(cfg, buses[0], rate_hz=rate, lockstep=lockstep)
    return emu, buses


def _client(cfg: object, bus: can.BusABC, torques: np.ndarray, timeout: float = 1.0
            ) -> PdoClient:
    """The network on ``bus`` commissioned (`drivers.commission`), every node started, the
    drives shut down (ready to enable): the client."""
    co = canopen_config_of(cfg.raw, cfg.path.parent)  # type: ignore[attr-defined]
    report = commission(bus, co)
    if not report.ok:
        bad = [n.problem for n in report.nodes if not n.ok]
        raise RuntimeError(f"commissioning the emulated network failed: {bad[0]}")
    client = PdoClient(bus, co, timeout=timeout)
    client.start()
    time.sleep(0.05)
    while bus.recv(0.0) is not None:
        pass
    client.command([0.0] * len(torques), cia402.SHUTDOWN)
    return client


@contextmanager
def _commissioned(cfg: object, lockstep: bool, rate: float
                  ) -> Iterator[tuple[Emulator, PdoClient, np.ndarray]]:
    """The emulator running on one end of a bus pair, the commissioned client on the other
    (`_client`) and the plant's static torques; the buses shut down after."""
    emu, buses = _pair(cfg, lockstep, rate)
    try:
        with emu:
            torques = emu.plant.static_torques()
            yield emu, _client(cfg, buses[1], torques), torques
    finally:
        for b in buses:
            b.shutdown()


def _lockstep(cfg: object, rate: float, cycles: int) -> dict[str, object]:
    with _commissioned(cfg, True, rate) as (emu, client, torques):
        client.cycle(torques, cia402.ENABLE_OPERATION)
        t0 = time.perf_counter()
        complete = sum(client.cycle(torques, cia402.ENABLE_OPERATION).complete
                       for _ in range(cycles))
        elapsed = time.perf_counter() - t0
    costs = emu.period_costs()[1:]
    return {"cycles": cycles, "complete": int(complete),
            "cycles_per_s": cycles / elapsed,
            "speed_vs_real_time": cycles / elapsed / rate,
            "physics_per_period": _pct(costs),
            "emulator_cpu_per_cycle_us": emu.stats.cpu_ns / emu.stats.syncs * 1e-3}


def _wall(cfg: object, rate: float, seconds: float) -> dict[str, object]:
    with _commissioned(cfg, False, rate) as (emu, client, torques):
        cycles = int(seconds * rate)
        complete, latencies = _paced(client, torques, rate, cycles)
        end_ns = time.perf_counter_ns()
        sim_time = emu.time
        wall = (end_ns - emu.stats.started_ns) * 1e-9
    st = emu.stats
    cpu = st.cpu_ns * 1e-9 / wall
    costs = emu.period_costs()
    return {"cycles": cycles, "complete": complete,
            "real_time_factor": sim_time / wall,
            "cpu_fraction": cpu, "headroom_x": 1.0 / cpu if cpu > 0 else float("inf"),
            "busy_wall_fraction": st.busy_ns * 1e-9 / wall,
            "physics_fraction": st.physics_ns * 1e-9 / wall,
            "max_lag_us": st.max_lag_ns * 1e-3, "late_steps": st.late_steps,
            "physics_per_period": _pct(costs),
            "sync_to_last_frame": _pct(latencies)}


def _paced(client: PdoClient, torques: np.ndarray, rate: float, cycles: int
           ) -> tuple[int, np.ndarray]:
    """SYNC on absolute deadlines; returns (complete cycles, SYNC → last frame ns)."""
    period_ns = round(1e9 / rate)
    latencies = np.empty(cycles, dtype=np.int64)
    complete = 0
    t0 = time.perf_counter_ns()
    for k in range(cycles):
        deadline = t0 + k * period_ns
        while (now := time.perf_counter_ns()) < deadline - 200_000:
            time.sleep((deadline - now - 200_000) * 1e-9)
        while time.perf_counter_ns() < deadline:
            pass
        s0 = time.perf_counter_ns()
        ans = client.sync()
        latencies[k] = time.perf_counter_ns() - s0
        complete += ans.complete
        client.command(torques, cia402.ENABLE_OPERATION)
    return complete, latencies


def _two_processes(cfg: object, rate: float, lockstep: bool, cycles: int, server: str
                   ) -> dict[str, object]:
    """``cdrpr emulate`` as its own process; ``server``: "relay" / "remote" (a bridge process
    between the two) or "serve" (the emulator is the server, one TCP hop)."""
    import json
    import subprocess
    import sys

    from cdrpr.sim.bridge import Bridge, tune_remote_bus

    cmd = [sys.executable, "-m", "cdrpr.tools.cli", "emulate", "--rate", str(rate),
           "--wall-timeout", "120", "--idle-timeout", "10"]
    if lockstep:
        cmd.append("--lockstep")
    if getattr(cfg, "path", None) is not None:
        cmd += ["--config", str(cfg.path)]  # type: ignore[attr-defined]
    bridge = None
    if server == "serve":
        cmd.append("--serve")
    else:
        bridge = Bridge(channel=f"bench-{uuid.uuid4().hex[:8]}", server=server).start()
        cmd += ["--interface", "remote", "--channel", bridge.url]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    bus = None
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())
        url = bridge.url if bridge is not None else ready["bridge_url"]
        bus = can.Bus(interface="remote", channel=url)
        tune_remote_bus(bus)
        hold = Plant(cfg.robot, cfg.emulator).static_torques()  # type: ignore[attr-defined]
        client = _client(cfg, bus, hold, timeout=2.0 if lockstep else 0.1)
        if lockstep:
            t0 = time.perf_counter()
            complete = sum(client.cycle(hold, cia402.ENABLE_OPERATION).complete
                           for _ in range(cycles))
            elapsed = time.perf_counter() - t0
            return {"cycles": cycles, "complete": complete, "cycles_per_s": cycles / elapsed}
        complete, lat = _paced(client, hold, rate, cycles)
        in_window = int(np.sum(lat <= 0.5e9 / rate))
        return {"cycles": cycles, "complete": complete,
                "complete_within_half_period": in_window,
                "share_complete": in_window / cycles, "sync_to_last_frame": _pct(lat)}
    finally:
        if bus is not None:
            bus.shutdown()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        if bridge is not None:
            bridge.stop()


TRANSPORTS = ("serve", "relay", "remote")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    rate = args.rate
    n = cfg.emulator.steps_per_cycle(rate)
    out = {"physics_rate_hz": cfg.emulator.physics_rate_hz, "rate_hz": rate,
           "steps_per_period": n,
           "plant": _plant_alone(cfg, rate, args.plant_periods),
           "lockstep": _lockstep(cfg, rate, args.lockstep_cycles),
           "wall": _wall(cfg, rate, args.wall_seconds)}
    if args.bridge:
        for server in TRANSPORTS:
            out[f"bridge_{server}_lockstep"] = _two_processes(
                cfg, rate, True, args.lockstep_cycles // 2, server)
            out[f"bridge_{server}_wall"] = _two_processes(
                cfg, rate, False, int(args.wall_seconds * rate), server)
    base = out["plant"]["median_us"]
    for key in ("lockstep", "wall"):
        ppp = out[key]["physics_per_period"]  # type: ignore[index]
        ppp["ratio_to_plant"] = ppp["median_us"] / base
    if args.json:
        print(jsonout.dumps(out))
        return 0
    p = out["plant"]
    print(f"emulator at {cfg.emulator.physics_rate_hz:g} Hz physics, {rate:g} Hz SYNC "
          f"({n} steps per period)")
    print(f"{'physics per period':<22} {'median µs':>10} {'p99 µs':>9} {'×plant':>7}")
    print(f"{'plant alone':<22} {p['median_us']:10.1f} {p['p99_us']:9.1f} {1.0:7.2f}   "
          f"(plant alone could run {p['rtf']:.2f}× real time)")
    for name, key in (("lockstep emulator", "lockstep"), ("wall-clock emulator", "wall")):
        q = out[key]["physics_per_period"]  # type: ignore[index]
        print(f"{name:<22} {q['median_us']:10.1f} {q['p99_us']:9.1f} "
              f"{q['ratio_to_plant']:7.2f}")
    for how in ("CANopen PDOs",):
        lk, w = out["lockstep"], out["wall"]
        print(f"{how}, lockstep: {lk['cycles_per_s']:.0f} cycles/s = "
              f"{lk['speed_vs_real_time']:.2f}× real time ({lk['complete']}/{lk['cycles']} "
              f"complete cycles; emulator CPU {lk['emulator_cpu_per_cycle_us']:.0f} µs per "
              "cycle)")
        lat = w["sync_to_last_frame"]  # type: ignore[index]
        print(f"{how}, wall clock: real-time factor {w['real_time_factor']:.4f}; emulator "
              f"CPU {100 * w['cpu_fraction']:.1f} % of the wall time -> headroom "
              f"{w['headroom_x']:.2f}×; max lag {w['max_lag_us']:.0f} µs, late steps "
              f"{w['late_steps']}; SYNC → last sensor frame median {lat['median_us']:.0f} µs, "
              f"p99 {lat['p99_us']:.0f} µs; {w['complete']}/{w['cycles']} complete cycles")
    if args.bridge:
        for server in TRANSPORTS:
            bl, bw = out[f"bridge_{server}_lockstep"], out[f"bridge_{server}_wall"]
            lat = bw["sync_to_last_frame"]  # type: ignore[index]
            how = {"serve": "emulate --serve, one hop", "relay": "relay bridge",
                   "remote": "python-can-remote bridge"}[server]
            print(f"two processes ({how}): lockstep "
                  f"{bl['cycles_per_s']:.0f} cycles/s; wall clock "
                  f"{100 * bw['share_complete']:.1f} % of cycles complete within half a "
                  f"period, SYNC → last sensor frame median {lat['median_us']:.0f} µs, "
                  f"p99 {lat['p99_us']:.0f} µs")
    return 0
