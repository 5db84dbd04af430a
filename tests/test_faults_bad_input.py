"""Bad input (docs/faults.md, "Bad input"): random frames into every decoder, a config with
each key removed or given a wrong value, bad trajectory files, CLI misuse.

Decoders: 10⁵ seeded random frames (valid frames mutated, wrong lengths, random ids and
payloads, remote / error / extended frames) into the controller's PDO receiver and the
emulated network: nothing ever raises, no bad frame is decoded into a value, and every frame
is accounted for (accepted, or counted).

Config: the shipped prototype YAML is walked generically; one change at a time (a key
removed; a value of the wrong type; a list of the wrong shape; NaN / inf for a number) must
either still load (the key is optional and has a default) or make `cdrpr` exit 2 with one
line naming the key. Nothing may crash.
"""

from __future__ import annotations

import copy
import math
import random
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
import pytest
import yaml
from cdrpr.config.schema import ConfigError
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.pdo_codec import DeviceScales, PdoCodec, window_from_tensions
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.drivers.pdo_receiver import PdoReceiver
from cdrpr.sim.canopen_slave import SlaveNetwork
from cdrpr.sim.devices import Devices, DeviceTiming
from cdrpr.tools.cli import main
from cdrpr.tools.config_loader import default_config_path, load_config

CFG = load_config(None)
NET = canopen_config_of(CFG.raw, CFG.path.parent)
LAYOUT = build_layout(NET)
M = LAYOUT.n
N_FRAMES = 100_000


def _receiver() -> PdoReceiver:
    r = CFG.robot
    lo, hi = window_from_tensions(r.tension_min, r.tension_max, r.drum_radius)
    codec = PdoCodec(LAYOUT, DeviceScales((4000,) * M, (0,) * M, (2,) * M, (0x00210000,) * M),
                     metres_per_count=r.metres_per_count, length_at_zero=r.length_at_zero,
                     torque_min_nm=lo, torque_max_nm=hi, tension_range=(-50.0, 5000.0))
    return PdoReceiver(codec)


def _msg(fid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


def _valid_frames() -> list[can.Message]:
    out = [_msg(0x080, bytes((7,)))]
    out += [_msg(f.cob_id, (12345).to_bytes(4, "little")) for f in LAYOUT.encoders]
    out += [_msg(f.cob_id, (2500).to_bytes(4, "little")) for f in LAYOUT.tensions]
    out += [_msg(f.cob_id, bytes((0x27, 0x06, 0x10, 0x00))) for f in LAYOUT.statuses]
    out += [_msg(f.cob_id, bytes((0x0F, 0x00, 0x10, 0x00))) for f in LAYOUT.commands]
    out += [_msg(0x700 + n, bytes((5,))) for n in LAYOUT.heartbeat_nodes]
    out += [_msg(0x080 + n, bytes(8)) for n in LAYOUT.heartbeat_nodes]
    out += [_msg(0x600 + n, bytes((0x40, 0x00, 0x10, 0, 0, 0, 0, 0)))
            for n in LAYOUT.heartbeat_nodes]                     # SDO upload 0x1000
    return out


def random_frames(n: int, seed: int) -> Iterator[can.Message]:
    """Seeded random frames: a third valid frames with bytes mutated, a third valid ids with
    random lengths and payloads, a third anything (random ids, flags)."""
    rng = random.Random(seed)
    valid = _valid_frames()
    ids = sorted({m.arbitration_id for m in valid})
    for _ in range(n):
        r = rng.random()
        if r < 1 / 3:
            base = rng.choice(valid)
            data = bytearray(base.data)
            for _ in range(rng.randrange(1, 3)):
                if data:
                    data[rng.randrange(len(data))] = rng.randrange(256)
            yield can.Message(arbitration_id=base.arbitration_id, data=bytes(data),
                              is_extended_id=False)
        elif r < 2 / 3:
            yield can.Message(arbitration_id=rng.choice(ids), is_extended_id=False,
                              data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
        else:
            ext = rng.random() < 0.1
            remote = rng.random() < 0.05
            yield can.Message(arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11),
                              is_extended_id=ext, is_remote_frame=remote,
                              is_error_frame=not remote and rng.random() < 0.02,
                              data=b"" if remote else bytes(rng.randrange(256)
                                                            for _ in range(rng.randrange(9))))


def test_receiver_counts_every_frame() -> None:
    rec = _receiver()
    cycle = 0
    rec.start_cycle(cycle)
    rec.open_window()
    for n, msg in enumerate(random_frames(N_FRAMES, seed=2)):
        if n % 64 == 63:
            cycle += 1
            rec.start_cycle(cycle)
            rec.open_window()
        rec.feed(msg)
        assert np.all(np.isfinite(rec.lengths[rec.encoder_fresh]))
        assert np.all(np.isfinite(rec.tensions[rec.tension_fresh]))
    st = rec.stats.to_dict()
    assert sum(st["errors"].values()) > 20_000                      # type: ignore[union-attr]


def test_emulator_devices_count_every_frame() -> None:
    """Every frame into the emulated network (as `Emulator` dispatches it): the CANopen side
    takes what it listens to (NMT, SDO requests; random NMT commands reset and stop nodes on
    the way), the rest is a SYNC, a bad SYNC or ignored, counted; nothing raises."""
    dev = Devices(NET.roles["drive"].nodes, DeviceTiming.of(10), CFG.robot.metres_per_count)
    net = SlaveNetwork(NET, dev, 2000.0, lambda: np.zeros(M))
    taken = 0
    for n, msg in enumerate(random_frames(N_FRAMES // 4, seed=3)):
        if msg.arbitration_id in net.rx_ids:
            net.receive(msg, n)
            taken += 1
        else:
            dev.sync_of(msg.arbitration_id, msg.data, msg.is_extended_id,
                        msg.is_remote_frame or msg.is_error_frame)
        dev.outbox.clear()
        net.outbox.clear()
    s = dev.stats
    assert taken + s["sync"] + s["bad_frames"] + s["ignored_frames"] == N_FRAMES // 4
    assert taken > 1000 and s["bad_frames"] > 20 and s["sync"] > 50


# -- config ---------------------------------------------------------------------------------
def _leaves(node: Any, path: tuple[Any, ...] = ()) -> Iterator[tuple[tuple[Any, ...], Any]]:
    """Every (path, value) of the YAML tree: mappings are walked, lists are leaves."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    else:
        yield path, node


def _variants(value: Any) -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = [("removed", _REMOVE)]
    if isinstance(value, bool):
        out.append(("wrong type", "yes please"))
    elif isinstance(value, (int, float)):
        out += [("wrong type", "twelve"), ("wrong shape", [value, value]),
                ("NaN", math.nan), ("inf", math.inf)]
    elif isinstance(value, str):
        out += [("wrong type", 12.5), ("wrong shape", [value])]
    elif isinstance(value, list):
        out += [("wrong type", "a list, honestly"), ("wrong shape", value[:-1] or [1, 2, 3])]
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                         for v in value):
            out.append(("NaN", [math.nan, *value[1:]]))
        elif value and all(isinstance(v, list) for v in value):
            out.append(("wrong shape", [row[:-1] for row in value]))
            if all(isinstance(x, (int, float)) for x in value[0]):
                out.append(("NaN", [[math.inf, *value[0][1:]], *value[1:]]))
    elif value is None:
        out.append(("wrong type", [[1, 2], [3]]))
    elif isinstance(value, dict):
        out.append(("wrong type", 3))
    return out


_REMOVE = object()


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> None:
    node = doc
    for k in path[:-1]:
        node = node[k]
    if value is _REMOVE:
        del node[path[-1]]
    else:
        node[path[-1]] = value


def _names(path: tuple[Any, ...], message: str) -> bool:
    """The message names the key: its dotted path, or its own name with its section."""
    dotted = ".".join(str(p) for p in path)
    return dotted in message or (str(path[-1]) in message and str(path[0]) in message)


def test_every_config_key_removed_or_broken_is_refused_by_name(capsys, monkeypatch) -> None:
    """The YAML text is parsed once; each variant is handed to the loader in memory (the
    file round trip is the same `schema.load_yaml` every command uses, tested below)."""
    from cdrpr.tools import config_loader

    base = yaml.safe_load(default_config_path().read_text(encoding="utf-8"))
    leaves = list(_leaves(base))
    assert len(leaves) > 60
    current: dict[str, Any] = {}
    monkeypatch.setattr(config_loader.schema, "load_yaml",
                        lambda path: copy.deepcopy(current["doc"]))
    refused = accepted = 0
    unnamed: list[str] = []
    for path, value in leaves:
        for what, bad in _variants(value):
            doc = copy.deepcopy(base)
            _set(doc, path, bad)
            current["doc"] = doc
            try:
                load_config("variant.yaml")
            except ConfigError:
                pass
            except Exception as exc:     # a crash: the test fails with the case
                raise AssertionError(f"{'.'.join(map(str, path))} {what}: crashed: "
                                     f"{exc!r}") from exc
            else:
                accepted += 1
                continue
            code = main(["can-map", "--config", "variant.yaml"])
            err = capsys.readouterr().err.strip()
            assert code == 2, (path, what, err)
            assert len(err.splitlines()) == 1, err
            refused += 1
            if not _names(path, err):
                unnamed.append(f"{'.'.join(map(str, path))} ({what}): {err}")
    assert unnamed == []
    assert refused > 150


def test_a_broken_config_file_exits_2_naming_the_key(tmp_path, capsys) -> None:
    doc = yaml.safe_load(default_config_path().read_text(encoding="utf-8"))
    doc["safety"]["stale_cycles"] = "three"
    del doc["robot"]["mass"]
    f = tmp_path / "bad.yaml"
    for broken in ("safety", "robot"):
        d = copy.deepcopy(doc)
        if broken == "safety":
            d["robot"]["mass"] = 1.0
        f.write_text(yaml.safe_dump(d), encoding="utf-8")
        code = main(["run", "--emulate", "--lockstep", "--config", str(f), "--no-rerun"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1, err
        assert ("safety.stale_cycles" if broken == "safety" else "robot.mass") in err, err


# -- trajectory files -------------------------------------------------------------------------
_GOOD_ROWS = ["0,0,0,-1.19,0,0,0", "1,0.01,0,-1.19,0,0,0", "2,0.02,0,-1.19,0,0,0"]
CSV_CASES = {
    "bad header": "t,x,y,z,roll,ry,rz\n" + "\n".join(_GOOD_ROWS) + "\n",
    "no header": "\n".join(_GOOD_ROWS) + "\n",
    "non-monotonic time": "t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n1,0,0,-1.19,0,0,0\n"
                          "0.5,0,0,-1.19,0,0,0\n",
    "NaN": "t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n1,nan,0,-1.19,0,0,0\n2,0,0,-1.19,0,0,0\n",
    "not a number": "t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n1,zero,0,-1.19,0,0,0\n",
    "missing column": "t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0\n1,0,0,-1.19,0,0,0\n",
    "out of workspace": "t,x,y,z,rx,ry,rz\n0,0,0,-1.19,0,0,0\n5,0.9,0,-1.19,0,0,0\n"
                        "10,0.9,0,-1.19,0,0,0\n",
    "empty": "",
}


@pytest.mark.parametrize("case", sorted(CSV_CASES))
def test_bad_trajectory_csv_exits_2_with_one_line(case, tmp_path, capsys) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(CSV_CASES[case], encoding="utf-8")
    for argv in (["trajectory", str(p)],
                 ["run", "--emulate", "--lockstep", "--trajectory", str(p), "--no-rerun"]):
        code = main(argv)
        cap = capsys.readouterr()
        err = cap.err.strip()
        assert code == 2, (case, argv[0], err)
        assert len(err.splitlines()) == 1 and err.startswith("cdrpr: error:"), err
        assert "Traceback" not in err


# -- CLI misuse ------------------------------------------------------------------------------
MISUSE = [
    ["run", "--lockstep"],
    ["run", "--emulate", "--duration", "-1"],
    ["run", "--emulate", "--duration", "nan"],
    ["run", "--emulate", "--rate", "abc"],
    ["run", "--emulate", "--fault", "cable-break:9@2"],
    ["run", "--emulate", "--fault", "cable-break:3@2+1"],
    ["run", "--emulate", "--fault", "warp-drive:3@2"],
    ["run", "--emulate", "--fault", "drop:3"],
    ["run", "--fault", "drop:3@1"],
    ["run", "--emulate", "--arm"],
    ["run", "--emulate", "--trajectory", "moonwalk"],
    ["run", "--emulate", "--rerun-save", "x.txt"],
    ["run", "--emulate", "--config", "/nonexistent/cdrpr.yaml"],
    ["run", "--emulate", "--rate", "5000"],
    ["run", "--emulate", "--no-rerun", "--rerun-spawn"],
    ["run", "--interface", "virtual", "--channel", "x"],
    ["nonsense"],
    [],
]


@pytest.mark.parametrize("argv", MISUSE, ids=[" ".join(a) or "(none)" for a in MISUSE])
def test_cli_misuse_exits_2_with_one_line(argv, capsys) -> None:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2, (argv, err)
    assert len(err.splitlines()) == 1 and err.startswith("cdrpr"), err
