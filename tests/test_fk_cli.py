"""`cdrpr fk`: the JSON contract, --batch (file, stdin, warm and --cold), exit codes."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from cdrpr.tools.cli import main

HOME = [0.0, 0.0, -1.19, 0.0, 0.0, 0.0]
POSES = [[0.05 * k, -0.03 * k, -1.19 + 0.02 * k, 0.01 * k, -0.02 * k, 0.015 * k]
         for k in range(5)]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(["fk", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def ik(capsys, pose: list[float]) -> list[float]:
    assert main(["ik", "--pose", *map(str, pose)]) == 0
    return json.loads(capsys.readouterr().out)["lengths"]


def test_single_solve_contract_and_round_trip(capsys) -> None:
    pose = POSES[3]
    lengths = ik(capsys, pose)
    code, out, err = run(capsys, "--lengths", *map(repr, lengths))
    assert code == 0 and err == ""
    doc = json.loads(out)
    assert set(doc) == {"pose", "converged", "iterations", "residual_m"}
    assert doc["converged"] is True and isinstance(doc["iterations"], int)
    assert doc["residual_m"] < 1e-9
    np.testing.assert_allclose(doc["pose"], pose, atol=1e-9)


@pytest.mark.parametrize("method", ["direct", "ta"])
def test_method_option(capsys, method) -> None:
    lengths = ik(capsys, POSES[2])
    code, out, _ = run(capsys, "--lengths", *map(repr, lengths), "--method", method)
    assert code == 0
    np.testing.assert_allclose(json.loads(out)["pose"], POSES[2], atol=1e-9)


@pytest.mark.parametrize("cold", [False, True])
def test_batch_file_in_order(capsys, tmp_path, cold) -> None:
    rows = [ik(capsys, p) for p in POSES]
    path = tmp_path / "lengths.json"
    path.write_text(json.dumps(rows))
    code, out, _ = run(capsys, "--batch", str(path), *(["--cold"] if cold else []))
    assert code == 0
    docs = json.loads(out)
    assert len(docs) == len(POSES)
    for doc, pose in zip(docs, POSES, strict=True):
        assert set(doc) == {"pose", "converged", "iterations", "residual_m"}
        np.testing.assert_allclose(doc["pose"], pose, atol=1e-9)


def test_batch_from_stdin(capsys, monkeypatch) -> None:
    rows = [ik(capsys, p) for p in POSES[:2]]
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(rows)))
    code, out, _ = run(capsys, "--batch", "-")
    assert code == 0 and len(json.loads(out)) == 2


def test_a_failed_solve_says_why_and_exits_1(capsys) -> None:
    lengths = ik(capsys, HOME)
    lengths[4] += 0.05
    code, out, _ = run(capsys, "--lengths", *map(repr, lengths))
    doc = json.loads(out)
    assert code == 1 and doc["converged"] is False and doc["pose"] is None
    assert doc["failure"].startswith("inconsistent lengths")


@pytest.mark.parametrize(("argv", "message"), [
    (["--lengths", "1", "1", "1", "1", "1", "1", "1"], "--lengths: expected 8 numbers, got 7"),
    (["--lengths", "1", "1", "1", "x", "1", "1", "1", "1"], "value 4 is not a number: 'x'"),
    (["--lengths", *["1"] * 7, "nan"], "value 8 is not finite"),
    (["--batch", "/nonexistent/lengths.json"], "--batch: cannot read"),
    (["--lengths", *["1.2"] * 8, "--method", "newton"], "invalid choice: 'newton'"),
    (["--lengths", *["1.2"] * 8, "--cold"], "--cold: only with --batch"),
    ([], "one of the arguments --lengths --batch is required"),
])
def test_bad_input_exits_2_with_one_line(capsys, argv, message) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err


@pytest.mark.parametrize(("text", "message"), [
    ("{", "is not JSON"),
    ('{"a": 1}', "expected a JSON array of 8-number arrays, got dict"),
    ("[[1, 2, 3]]", "item 0: expected 8 numbers, got 3 values"),
    ('[[1, 1, 1, 1, 1, 1, 1, "a"]]', "item 0 value 8 is not a number"),
    ("[[1, 1, 1, 1, 1, 1, 1, true]]", "item 0 value 8 is not a number"),
    ("[[1, 1, 1, 1, 1, 1, 1, NaN]]", "item 0 value 8 is not finite"),
    ("[5]", "item 0: expected 8 numbers, got int"),
])
def test_bad_batch_exits_2(capsys, tmp_path, text, message) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    code, out, err = run(capsys, "--batch", str(path))
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and message in err, err


def test_ik_outside_the_workspace_warns_on_stderr(capsys) -> None:
    """Lengths are geometry and still printed; a pose `calibrate` would refuse is named."""
    assert main(["ik", "--pose", "0", "0", "-1.19", "0", "0", "0.5"]) == 0
    out = capsys.readouterr()
    assert len(json.loads(out.out)["lengths"]) == 8
    err = out.err.strip().splitlines()
    assert len(err) == 1 and "warning" in err[0] and "outside the workspace" in err[0]
    assert "rz" in err[0] and "0.5 rad" in err[0] and "angle_max[2] = 0.45 rad" in err[0]
    assert main(["ik", "--pose", "0.4", "0", "-1.19", "0", "0", "0"]) == 0
    err = capsys.readouterr().err
    assert "x = 0.4000 m is above workspace.position_max[0] = 0.3000 m" in err
    ik(capsys, HOME)   # inside: nothing on stderr
    assert capsys.readouterr().err == ""
