"""Bad input (docs/faults.md, "Bad input"): random frames into every decoder, a config with
each key removed or given a wrong value, bad trajectory files, CLI misuse.

Decoders: 10⁵ seeded random frames (valid frames mutated, wrong lengths, random ids and
payloads, remote / error / extended frames) into the codec, the controller's receiver and
the emulator's devices: nothing but `DecodeError` ever leaves a decoder, and every frame is
accounted for (accepted, or counted under an error kind).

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
from cdrpr.drivers.codec import Codec, DecodeError, ErrorKind
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.receiver import CycleReceiver
from cdrpr.sim.devices import Devices, DeviceTiming
from cdrpr.tools.cli import main
from cdrpr.tools.config_loader import default_config_path, load_config

CFG = load_config(None)
FM = FrameMap.load(CFG.can.dbc)
N_FRAMES = 100_000


def _codec() -> Codec:
    r = CFG.robot
    return Codec(FM, r.tension_min, r.tension_max, r.drum_radius)


def _valid_frames(codec: Codec) -> list[can.Message]:
    out = [codec.sync(7)]
    for i in range(8):
        out += [codec.encoder(i, 12345, 7), codec.tension(i, 25.0, 7),
                codec.drive_command(i, 0.9, 0x0F, 7), codec.drive_status(i, 4, 0.9, 0, 7),
                codec.heartbeat(FM.drive_node_ids[i], 5), codec.emcy(FM.drive_node_ids[i], 0)]
    return out


def random_frames(n: int, seed: int) -> Iterator[can.Message]:
    """Seeded random frames: a third valid frames with bytes mutated, a third valid ids with
    random lengths and payloads, a third anything (random ids, flags)."""
    rng = random.Random(seed)
    valid = _valid_frames(_codec())
    ids = sorted(FM.by_id)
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


def test_codec_decode_never_crashes_and_rejects_with_a_kind() -> None:
    codec = _codec()
    decoded = rejected = 0
    kinds: set[ErrorKind] = set()
    for msg in random_frames(N_FRAMES, seed=1):
        try:
            frame = codec.decode(msg)
        except DecodeError as exc:
            rejected += 1
            kinds.add(exc.kind)
            continue
        decoded += 1
        info = FM.by_id[msg.arbitration_id]
        assert len(msg.data) == info.length and not msg.is_extended_id
        assert frame.KIND is info.kind
        for v in frame:
            if isinstance(v, float):
                assert math.isfinite(v)
    assert decoded + rejected == N_FRAMES
    assert decoded > 1000 and rejected > 50_000
    assert {ErrorKind.UNKNOWN_ID, ErrorKind.WRONG_LENGTH, ErrorKind.OUT_OF_RANGE,
            ErrorKind.NOT_DATA} <= kinds


def test_receiver_counts_every_frame() -> None:
    r = CFG.robot
    rec = CycleReceiver(_codec(), r.metres_per_count, r.length_at_zero)
    cycle = 0
    rec.start_cycle(cycle)
    for n, msg in enumerate(random_frames(N_FRAMES, seed=2)):
        if n % 64 == 63:
            cycle += 1
            rec.start_cycle(cycle)
        rec.feed(msg)
        assert np.all(np.isfinite(rec.lengths[rec.encoder_fresh]))
    st = rec.stats
    accepted = sum(st.received)
    errors = sum(st.total(k) for k in ErrorKind)
    # a counter gap is counted beside the frame it came with (which is accepted)
    assert accepted + errors - st.total(ErrorKind.COUNTER_GAP) == N_FRAMES
    assert accepted > 1000 and errors > 50_000
    lo = r.length_at_zero + r.metres_per_count * FM.signal(
        next(i.kind for i in FM.frames if i.frame_id == FM.encoder_ids[0]), "Counts").raw_min
    assert np.all(rec.lengths[np.isfinite(rec.lengths)] >= lo.min() - 1e-9)


def test_emulator_devices_count_every_frame() -> None:
    timing = DeviceTiming.from_map(FM, 2000.0, 10)
    dev = Devices(_codec(), FM, timing, CFG.robot.metres_per_count)
    for n, msg in enumerate(random_frames(N_FRAMES, seed=3)):
        dev.receive(msg, n)
        dev.outbox.clear()
    s = dev.stats
    assert s["sync"] + s["drive_cmd"] + s["bad_frames"] + s["ignored_frames"] == N_FRAMES
    assert s["bad_frames"] > 1000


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
