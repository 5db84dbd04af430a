"""`cdrpr run`: the controller service — against the emulated prototype or on a rig.

    cdrpr run --emulate [--trajectory NAME|FILE.csv] [--duration S] [--rate HZ] [--lockstep]
              [--report FILE.json] [--rerun-save F.rrd | --rerun-spawn | --rerun-connect URL |
              --rerun-serve [ADDR]] [--fault KIND[:N]@T] [--config FILE] [--can-log FILE]
    cdrpr run --interface I --channel C --arm [--commissioned] [...]

With ``--emulate`` and ``--lockstep`` the emulator runs in-process on python-can's virtual bus
and the physics advances one period per SYNC (deterministic). With ``--emulate`` alone (wall
clock) the emulator runs as its own process, the bus server on 127.0.0.1 (`cdrpr emulate
--serve`: no bridge process between them), so the controller's timing is real. Without
``--emulate`` the bus is the rig's, and the drives are enabled only with ``--arm``.
Either way the run is on the configured CANopen network (drivers/canopen_hardware.py): it
commissions the nodes first (the emulated ones too) unless ``--commissioned`` says a rig's bus
already is, then starts them.

Exit status: 0 for a completed run; 1 for a safe stop or an aborted run, with a one-line
reason on stderr; 130 (SIGINT, Ctrl-C) or 143 (SIGTERM) for a run stopped by a signal, its
report complete and its exit "aborted"; 1 when a node is absent or not as configured at
commissioning (named, with the object); 2 for bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from cdrpr.controller.dynamics import TaskSpaceDynamics
from cdrpr.controller.feasibility import check_trajectory
from cdrpr.controller.supervisor import Outcome
from cdrpr.controller.trajectory import NAMES, make_trajectory
from cdrpr.drivers.budget import canopen_budget
from cdrpr.drivers.bus import BusError, open_bus
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.tools import interrupt, jsonout
from cdrpr.tools.can_args import add_bus_arguments, bus_settings
from cdrpr.tools.cmd_emulate import fault_argument
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.errors import UsageError
from cdrpr.tools.numbers import RATE_HZ, SECONDS, SEED
from cdrpr.tools.rate_check import check_rate
from cdrpr.tools.service import ControllerChoice, build_loop
from cdrpr.tools.session import (
    RunResult,
    make_report,
    recorded,
    run_lockstep,
    run_wall_emulated,
    stop_on_signals,
    telemetry,
)

DEFAULT_TRAJECTORY = "wave"
DEFAULT_DURATION_S = 20.0
DEFAULT_RECORDING = "cdrpr-run.rrd"
#: the report's fields that `cdrpr run` prints on stdout (the whole report: --report)
SUMMARY_FIELDS = ("trajectory", "cycles", "exit", "tracking", "tracking_estimate",
                  "monitoring", "warnings")




def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="the controller service (against the emulator or a rig)")
    p.add_argument("--emulate", action="store_true",
                   help="run against the emulated prototype (default: the bus of a rig)")
    p.add_argument("--lockstep", action="store_true",
                   help="with --emulate: in-process emulator, one physics period per SYNC "
                        "(deterministic); default: wall clock, emulator in its own process")
    p.add_argument("--arm", action="store_true",
                   help="allow enabling the drives on a real bus (not needed with --emulate)")
    p.add_argument("--commissioned", action="store_true",
                   help="the bus is already commissioned (cdrpr commission): only read the "
                        "nodes' units and check their PDOs, then start them")
    p.add_argument("--trajectory", default=None, metavar="NAME|FILE.csv",
                   help=f"reference: {', '.join(NAMES)} or a CSV t,x,y,z,rx,ry,rz "
                        f"(default: {DEFAULT_TRAJECTORY})")
    p.add_argument("--duration", type=SECONDS, metavar="S",
                   help="tracking time in seconds (default: the trajectory's own length, "
                        f"or {DEFAULT_DURATION_S:g} s for endless ones)")
    p.add_argument("--rate", type=RATE_HZ, metavar="HZ",
                   help="control rate (default: loop.rate_hz of the config); refused, with "
                        "the rates that work, when the CAN budget cannot carry it, the pose-rate "
                        "filter needs more, or the emulator's physics rate is no multiple of it")
    p.add_argument("--preset", default=None,
                   help="SMC gains preset (default: control.preset of the config; 'paper' = "
                        "the paper's gains for the trajectory)")
    p.add_argument("--no-disturbance-estimate", action="store_true",
                   help="switch the online disturbance estimate off (the paper's controller)")
    p.add_argument("--fault", type=fault_argument, action="append", default=[],
                   metavar="KIND[:N]@T",
                   help="with --emulate: inject a fault (repeatable); see cdrpr emulate --help")
    p.add_argument("--report", metavar="FILE.json", help="write the run report")
    p.add_argument("--config", help="config YAML (default: the shipped prototype)")
    p.add_argument("--seed", type=SEED, default=None, help="emulator sensor-noise seed")
    g = p.add_argument_group("telemetry (Rerun)")
    g.add_argument("--rerun-save", metavar="FILE.rrd", help="save a recording")
    g.add_argument("--rerun-spawn", action="store_true", help="spawn a local viewer")
    g.add_argument("--rerun-connect", metavar="URL", help="stream to a viewer (gRPC URL)")
    g.add_argument("--rerun-serve", nargs="?", const="127.0.0.1", metavar="ADDR",
                   help="serve gRPC for a remote viewer (127.0.0.1 unless ADDR is given)")
    g.add_argument("--no-rerun", action="store_true",
                   help="no telemetry at all (not even the default recording)")
    add_bus_arguments(p)
    p.set_defaults(handler=run)


# -- the run --------------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    _check_args(args)
    trajectory = args.trajectory or DEFAULT_TRAJECTORY
    preset = args.preset or _config_preset(cfg)
    rate = args.rate or cfg.loop.rate_hz
    network = canopen_config_of(cfg.raw, cfg.path.parent)
    settings = bus_settings(cfg.can, args)
    timing = _timing(settings)
    check_rate(rate, lambda r: canopen_budget(network, r, timing, settings.load_limit),
               cfg.emulator.physics_rate_hz if args.emulate else None)
    duration = _duration(args, cfg, trajectory)
    _precheck_trajectory(cfg, trajectory)
    choice = ControllerChoice(trajectory=trajectory, preset=preset, rate_hz=rate,
                              disturbance_estimate=False if args.no_disturbance_estimate
                              else None)
    sinks = _sinks(args)
    with interrupt.reports_aborted_runs():   # Ctrl-C: the aborted run's report, exit 130
        if args.emulate and args.lockstep:
            result = run_lockstep(cfg, choice, duration, faults=args.fault, seed=args.seed,
                                  sinks=sinks, can_log=args.can_log)
        elif args.emulate:
            result = _run_wall_emulated(cfg, args, choice, duration, sinks)
        else:
            result = _run_rig(cfg, args, choice, duration, settings, sinks)
    return _finish(args, cfg, result, trajectory, duration, rate)


def _config_preset(cfg: Config) -> str:
    from cdrpr.tools.service import control_config

    return control_config(cfg).preset


def _check_args(args: argparse.Namespace) -> None:
    if args.lockstep and not args.emulate:
        raise UsageError("--lockstep needs --emulate (a rig runs on the wall clock)")
    if args.fault and not args.emulate:
        raise UsageError("--fault needs --emulate (faults are injected by the emulator)")
    if args.emulate and (args.interface or args.channel):
        raise UsageError("--emulate chooses the bus itself: drop --interface / --channel")
    if args.emulate and args.arm:
        raise UsageError("--arm is for a real bus; the emulator needs no arming")
    if args.emulate and args.commissioned:
        raise UsageError("--commissioned is for a real bus; the emulated network is "
                         "commissioned by the run")
    if args.rerun_save and not str(args.rerun_save).endswith(".rrd"):
        raise UsageError(f"--rerun-save: the file must end in .rrd, got {args.rerun_save!r}")


def _timing(settings: Any) -> Any:
    from cdrpr.drivers.budget import BusTiming

    kwargs: dict[str, Any] = {}
    if settings.bitrate:
        kwargs["bitrate"] = settings.bitrate
    if settings.fd:
        kwargs["fd"] = True
        if settings.data_bitrate:
            kwargs["data_bitrate"] = settings.data_bitrate
    return BusTiming(**kwargs)


def _duration(args: argparse.Namespace, cfg: Config, trajectory: str) -> float:
    if args.duration is not None:
        return float(args.duration)
    traj = make_trajectory(trajectory, np.array(cfg.robot.home_pose), cfg.robot)
    natural = float(traj.duration)
    return natural if math.isfinite(natural) else DEFAULT_DURATION_S


def _precheck_trajectory(cfg: Config, trajectory: str) -> None:
    """Refuse a trajectory that leaves the workspace or the wrench-feasible set before
    anything starts (from the configured start pose; the loop checks again from the pose
    the platform is really at)."""
    traj = make_trajectory(trajectory, np.array(cfg.robot.home_pose), cfg.robot)
    check_trajectory(traj, cfg.robot, TaskSpaceDynamics(cfg.robot))


def _sinks(args: argparse.Namespace) -> Any:
    from cdrpr.tools.telemetry_sinks import TelemetrySinks

    if args.no_rerun:
        if args.rerun_save or args.rerun_spawn or args.rerun_connect or args.rerun_serve:
            raise UsageError("--no-rerun contradicts the other --rerun-* flags")
        return None
    save = args.rerun_save
    if not (save or args.rerun_spawn or args.rerun_connect or args.rerun_serve):
        save = DEFAULT_RECORDING  # the main job works with no display: save a recording
    return TelemetrySinks(save=Path(save) if save else None, spawn=args.rerun_spawn,
                          connect=args.rerun_connect, serve=args.rerun_serve)


def _run_wall_emulated(cfg: Config, args: argparse.Namespace, choice: ControllerChoice,
                       duration: float, sinks: Any) -> RunResult:
    return run_wall_emulated(cfg, choice, duration, config_path=args.config,
                             faults=args.fault, seed=args.seed, sinks=sinks,
                             can_log=args.can_log)


def _run_rig(cfg: Config, args: argparse.Namespace, choice: ControllerChoice,
             duration: float, settings: Any, sinks: Any) -> RunResult:
    if not args.arm:
        raise UsageError("a real bus: the drives are enabled only with --arm (or use "
                         "--emulate to run against the emulated prototype)")
    try:
        raw = open_bus(settings)
    except BusError as exc:
        raise UsageError(str(exc)) from None
    bus, recorder = recorded(raw, args.can_log)
    try:
        with telemetry(cfg, sinks, choice.rate_hz or cfg.loop.rate_hz) as tel:
            loop = build_loop(cfg, bus, choice=choice, lockstep=False, duration_s=duration,
                              telemetry=tel, commissioned=args.commissioned)
            with stop_on_signals(loop):
                loop.run()
    finally:
        if recorder is not None:
            recorder.stop()
        raw.shutdown()
    return RunResult(loop, None, "rig", {})


# -- after the run ------------------------------------------------------------------------
def _finish(args: argparse.Namespace, cfg: Config, result: RunResult, trajectory: str,
            duration: float, rate: float) -> int:
    sup = result.loop.supervisor
    outcome = result.outcome
    report = make_report(cfg, result, trajectory=trajectory, duration_s=duration,
                         rate_hz=rate)
    if args.report:
        try:
            Path(args.report).write_text(jsonout.dumps(report) + "\n")
        except OSError as exc:
            print(f"cdrpr: error: --report: cannot write {args.report}: {exc}",
                  file=sys.stderr)
            return 2
    # the report's own fields under the report's own names: "tracking" is always against the
    # emulator's true pose (null without one), "tracking_estimate" against the FK estimate
    print(jsonout.dumps({k: report[k] for k in SUMMARY_FIELDS}))
    for warning in report["warnings"]:
        print(f"cdrpr: warning: {warning}", file=sys.stderr)
    if args.rerun_save or (not args.no_rerun and not (args.rerun_spawn or args.rerun_connect
                                                      or args.rerun_serve)):
        path = args.rerun_save or "cdrpr-run.rrd"
        print(f"recording saved: {path}  (open it with: rerun {path})", file=sys.stderr)
    if outcome is Outcome.COMPLETED:
        return 0
    reason = sup.fault.detail if sup.fault is not None else "the run did not complete"
    kind = sup.fault.kind if sup.fault is not None else outcome.value
    print(f"cdrpr: {outcome.value}: {kind}: {reason}", file=sys.stderr)
    signum = interrupt.requested()
    return interrupt.exit_status(signum) if signum is not None else 1
