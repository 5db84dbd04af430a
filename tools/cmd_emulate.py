"""`cdrpr emulate`: the emulated prototype as its own process, on a CAN bus.

    cdrpr emulate [--interface I --channel C] [--config FILE] [--lockstep] [--rate HZ]
                  [--fault KIND[:N]@T[+D]]... [--truth-log FILE.npz|.jsonl]
                  [--can-log FILE.blf|.asc|.log] [--duration S] [--wall-timeout S]
                  [--idle-timeout S] [--bridge [relay|remote]] [--serve [PORT]]

Two processes share a bus through a python-can-remote bridge (``--interface remote
--channel ws://127.0.0.1:PORT/``), or ``--bridge`` starts one on 127.0.0.1 and a free port
(`sim.bridge`) and prints its URL; ``--serve`` makes the emulator the server itself (one TCP
hop, no bridge process). stdout carries JSON lines: ``{"event": "ready", ...}``
once the devices have booted on the open bus (a peer may start sending SYNC), and
``{"event": "done", ...}`` with the run's counters at the end. SIGINT / SIGTERM end the run
cleanly (logs are closed).
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from types import FrameType
from typing import TYPE_CHECKING

from cdrpr.controller.loop_config import parse_loop_config
from cdrpr.controller.realtime import freeze_heap
from cdrpr.drivers.bus import BusError, open_bus
from cdrpr.drivers.recording import RecordingError
from cdrpr.sim.bridge import SERVERS, Bridge, BridgeError
from cdrpr.sim.faults import FaultSpecError, parse_fault
from cdrpr.tools.can_args import add_bus_arguments, bus_settings
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import COUNT, PORT, RATE_HZ, SECONDS, SEED

if TYPE_CHECKING:  # the emulator pulls in the plant (scipy): imported when the command runs
    import can
    from cdrpr.sim.emulator import Emulator
    from cdrpr.sim.faults import FaultSpec






def fault_argument(text: str) -> FaultSpec:
    """The argparse type of ``--fault`` (here and in ``cdrpr run``)."""
    try:
        return parse_fault(text)
    except FaultSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="the emulated prototype on a CAN bus (own process)")
    add_bus_arguments(p)
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance the physics one control period per SYNC (deterministic); "
                        "default: wall clock (real time)")
    p.add_argument("--rate", type=RATE_HZ,
                   help="control (SYNC) rate in Hz (default: loop.rate_hz of the config)")
    p.add_argument("--fault", type=fault_argument, action="append", default=[],
                   metavar="KIND[:N]@T",
                   help="inject a fault (repeatable): KIND[:N]@T[+D], N = device 1..8, T and "
                        "D seconds; kinds: drop, delay, corrupt, stuck-encoder, encoder-jump, "
                        "tension-dead, tension-bias, drive-fault, cable-break, bus-silence; "
                        "from power-on, N a node id in hex: node-absent:N, wrong-identity:N")
    p.add_argument("--truth-log", metavar="FILE",
                   help="ground truth per cycle (.npz at the end, or .jsonl streamed)")
    p.add_argument("--duration", type=SECONDS, help="stop after this much emulator time (s)")
    p.add_argument("--wall-timeout", type=SECONDS, help="stop after this much wall time (s)")
    p.add_argument("--idle-timeout", type=SECONDS,
                   help="stop when no SYNC came for this much wall time (s): the controller "
                        "is gone")
    p.add_argument("--command-timeout", type=COUNT, metavar="CYCLES",
                   help="drive command timeout in control periods "
                        "(default: emulator.command_timeout_cycles)")
    p.add_argument("--seed", type=SEED, help="sensor noise seed (default: emulator.seed)")
    p.add_argument("--bridge", nargs="?", const="relay", choices=SERVERS, default=None,
                   help="start a loopback bridge on 127.0.0.1 and a free port and run on it "
                        "(its URL is in the ready line); the server: relay (default, "
                        "sim.relay) or remote (python-can-remote's own)")
    p.add_argument("--serve", nargs="?", const=0, type=PORT, default=None, metavar="PORT",
                   help="be the bus server: python-can-remote clients connect to "
                        "ws://127.0.0.1:PORT/ (default: a free port; the URL is in the ready "
                        "line); one TCP hop, no bridge process (sim.relay.RelayBus)")
    p.set_defaults(handler=run)


def _emit(event: dict[str, object]) -> None:
    print(json.dumps(event), flush=True)


def run(args: argparse.Namespace) -> int:
    from cdrpr.sim.emulator import Emulator

    cfg = load_config(args.config)
    loop = getattr(cfg, "loop", None) or parse_loop_config(cfg.raw)
    rate = args.rate or loop.rate_hz
    settings = bus_settings(cfg.can, args)
    bridge: Bridge | None = None
    if args.serve is not None and (args.bridge is not None or args.interface is not None
                                   or args.channel is not None):
        raise UsageError("--serve is the bus itself: drop --bridge / --interface / --channel")
    if args.serve is not None and not 0 <= args.serve <= 65535:
        raise UsageError(f"--serve: port must be 0..65535, got {args.serve}")
    if args.bridge is not None:
        if args.interface not in (None, "remote") or args.channel is not None:
            raise UsageError("--bridge chooses the bus itself: drop --interface / --channel")
        try:
            bridge = Bridge(server=args.bridge).start()
        except BridgeError as exc:
            raise UsageError(f"--bridge: {exc}") from None
        settings = settings.with_overrides(interface="remote", channel=bridge.url)
    try:
        try:
            if args.serve is not None:
                from cdrpr.sim.relay import RelayBus

                bus = RelayBus(port=args.serve)
            else:
                bus = open_bus(settings)
        except BusError as exc:
            raise UsageError(str(exc)) from None
        except OSError as exc:
            raise UsageError(f"--serve: cannot listen on 127.0.0.1:{args.serve} "
                             f"({exc.strerror or exc})") from None
        try:
            faults = tuple(cfg.emulator_run.faults) + tuple(args.fault)
            kwargs: dict[str, object] = {"faults": faults}
            if args.command_timeout is not None:
                kwargs["command_timeout_cycles"] = args.command_timeout
            if args.seed is not None:
                kwargs["seed"] = args.seed
            try:
                emu = Emulator.from_config(cfg, bus, rate_hz=rate, lockstep=args.lockstep,
                                           can_log=args.can_log, truth_log=args.truth_log,
                                           keep_truth=False, **kwargs)
            except (ValueError, RecordingError) as exc:
                raise UsageError(str(exc)) from None
            return _serve(emu, args, bus, bridge, rate, faults)
        finally:
            bus.shutdown()
    finally:
        if bridge is not None:
            bridge.stop()


def _serve(emu: Emulator, args: argparse.Namespace, bus: can.BusABC, bridge: Bridge | None,
           rate: float, faults: tuple[FaultSpec, ...]) -> int:
    def on_signal(signum: int, frame: FrameType | None) -> None:
        emu.request_stop()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
        if not emu.lockstep:   # this process's own heap: no 50 ms collection mid-run
            freeze_heap()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    _emit({"event": "ready", "channel_info": getattr(bus, "channel_info", None),
           "bridge_url": bridge.url if bridge is not None else getattr(bus, "url", None),
           "lockstep": emu.lockstep, "rate_hz": rate,
           "physics_rate_hz": emu.config.physics_rate_hz,
           "faults": [str(f) for f in faults]})
    try:
        emu.run(duration=args.duration, wall_timeout=args.wall_timeout,
                idle_timeout=args.idle_timeout)
    finally:
        emu.close()
    st = emu.stats
    run_wall_s = (time.perf_counter_ns() - st.started_ns) * 1e-9 if st.syncs else 0.0
    # CPU: the whole process from "ready" to "done"; the emulator thread and the plant's steps
    # since the first SYNC (shares of one core: divide by wall_s, run_wall_s)
    _emit({"event": "done", "syncs": st.syncs, "last_cycle": emu.cycle,
           "emulator_time_s": emu.time, "physics_steps": st.physics_steps,
           "process_cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
           "thread_cpu_s": st.cpu_ns * 1e-9, "physics_s": st.physics_ns * 1e-9,
           "run_wall_s": run_wall_s,
           "frames_sent": st.frames_sent, "frames_received": st.frames_received,
           "devices": emu.devices.stats, "drive_states": list(emu.devices.states()),
           "drive_commands": [d.commands for d in emu.devices.drives],
           "cpu_s": round(st.cpu_ns * 1e-9, 3),
           "wake_lateness": None if emu.lockstep else emu.lateness.to_dict()})
    return 0
