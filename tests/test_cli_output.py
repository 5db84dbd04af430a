"""What the CLI says (issue 13, items 2, 4 and 8): rates refused with the rates that work,
lockstep BLF recordings, warnings and the summary of a degraded run, the report's labels in
the run summary, why tracking is null, what the soak's exit status judged, help text,
--version, error prefixes, one JSON style."""

from __future__ import annotations

import argparse
import json
import re

import can
import pytest
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.pdo_layout import build_layout
from cdrpr.tools import cli, cmd_soak, jsonout
from cdrpr.tools.cmd_run import SUMMARY_FIELDS
from cdrpr.tools.soak import RSS_GROWTH_LIMIT, verdict


def _main(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


# -- item 2: rates, recordings ----------------------------------------------------------------
@pytest.mark.parametrize(("rate", "why"), [
    ("40", "pose-rate filter's 20 Hz cut-off needs a rate above 40 Hz"),
    ("1e1", "pose-rate filter's 20 Hz cut-off"),
    ("150", "physics rate (emulator.physics_rate_hz = 2000 Hz) is not a whole multiple"),
    ("500", "the CAN bus cannot carry it"),
])
def test_a_rate_that_cannot_work_is_refused_with_the_rates_that_do(rate, why, capsys) -> None:
    code, out, err = _main(capsys, "run", "--emulate", "--lockstep", "--no-rerun",
                           "--rate", rate)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith(f"cdrpr: error: --rate {float(rate):g} Hz:")
    assert why in err
    assert err.rstrip().endswith("rates that work against the emulator: 80, 100, 125, 200 Hz")


def test_lockstep_blf_recording_reads_back_in_order_and_decodes(capsys, tmp_path) -> None:
    log = tmp_path / "bus.blf"
    code, _, err = _main(capsys, "run", "--emulate", "--lockstep", "--no-rerun",
                         "--trajectory", "hold", "--duration", "0.3", "--can-log", str(log))
    assert code == 0, err
    frames = list(can.LogReader(str(log)))
    stamps = [m.timestamp for m in frames]
    assert len(frames) > 1000 and stamps == sorted(stamps)
    assert {m.is_rx for m in frames} == {True, False}
    # the sensor PDOs decode with the run's own codecs (the configured layout, EDS units)
    layout = build_layout(canopen_config_of({}))
    sizes = {f.cob_id: f.length for f in (*layout.encoders, *layout.tensions)}
    pdos = [m for m in frames if m.is_rx and sizes.get(m.arbitration_id) == len(m.data)]
    assert len(pdos) > 500
    syncs = [m.data[0] for m in frames if m.arbitration_id == 0x080 and not m.is_rx]
    assert syncs[:3] == [1, 2, 3]        # the SYNC counter 1..240 (0x1019)


# -- item 4: a run says what happened ---------------------------------------------------------
def test_a_degraded_run_warns_and_its_summary_is_the_reports(capsys, tmp_path) -> None:
    report_path = tmp_path / "r.json"
    code, out, err = _main(capsys, "run", "--emulate", "--lockstep", "--no-rerun",
                           "--trajectory", "hold", "--duration", "3.5",
                           "--fault", "tension-dead:3@2", "--report", str(report_path))
    assert code == 0, err
    summary, report = json.loads(out), json.loads(report_path.read_text())
    assert summary == {k: report[k] for k in SUMMARY_FIELDS}   # same names, same numbers
    assert summary["tracking"]["samples"] > 0                  # the true pose's
    assert summary["tracking"] != summary["tracking_estimate"]
    assert summary["monitoring"]["degraded"] is True
    assert "cable 3 no longer watched by tension" in summary["monitoring"]["lost"][0]
    warnings = [ln for ln in err.splitlines() if ln.startswith("cdrpr: warning: ")]
    assert len(warnings) == 1 and "monitoring degraded: tension_sensor" in warnings[0]


def test_a_run_too_short_to_judge_says_why_tracking_is_null(capsys) -> None:
    code, out, err = _main(capsys, "run", "--emulate", "--lockstep", "--no-rerun",
                           "--trajectory", "hold", "--duration", "1")
    assert code == 0, err
    summary = json.loads(out)
    for key in ("tracking", "tracking_estimate"):
        assert summary[key]["rms_position_mm"] is None
        assert "1 s settling window" in summary[key]["note"]
        assert "run longer than 1 s (--duration)" in summary[key]["note"]
    assert summary["monitoring"] == {"degraded": False, "lost": []}
    assert any("settling window" in ln for ln in err.splitlines()
               if ln.startswith("cdrpr: warning: "))


def _soak_summary(growth: float) -> dict:
    return {"aborted": False, "interrupted_by": None, "undetected": [], "false_trips": [],
            "errors": [], "rss_kib": {"growth": growth, "growth_after_warm_up": growth}}


def test_the_soak_says_what_its_exit_status_judged(capsys, monkeypatch) -> None:
    import cdrpr.tools.soak as soak

    grown = _soak_summary(2 * RSS_GROWTH_LIMIT)
    v = verdict(grown)
    assert v["ok"] is False and v["failed"] == ["RSS growth below 10% (since the warm-up)"]
    assert v["checks"]["every fault detected"] and v["checks"]["no false trip"]
    assert verdict(_soak_summary(0.01))["ok"] is True
    monkeypatch.setattr(soak, "run_soak", lambda *a: _soak_summary(0.2))
    code, out, err = _main(capsys, "soak", "--minutes", "0.1")
    assert code == 1
    assert json.loads(out)["verdict"]["failed"] == v["failed"]
    assert err == "cdrpr: soak failed: RSS growth below 10% (since the warm-up)\n"
    assert cmd_soak.__doc__ and "verdict" in cmd_soak.__doc__


# -- item 8: help and output polish -----------------------------------------------------------
def _parsers():
    def walk(p: argparse.ArgumentParser, path: tuple[str, ...]):
        yield path, p
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    yield from walk(sp, (*path, name))
                for choice in a._choices_actions:
                    yield (*path, choice.dest, "(help)"), choice.help
    yield from walk(cli.build_parser(), ())


def test_help_texts_are_whole_sentences_without_markup() -> None:
    for path, item in _parsers():
        if isinstance(item, str):     # a sub-command's one-line help
            assert "`" not in item, (path, item)
            if path[:1] == ("bench",) and len(path) == 3:
                assert item.endswith("."), (path, item)     # not cut mid-sentence
            continue
        text = item.description or ""
        assert "`" not in text, (path, text)
        if text:
            assert text.rstrip().endswith((".", ")")), (path, text)
        for a in item._actions:
            if a.option_strings and a.help is not argparse.SUPPRESS:
                assert a.help, f"{' '.join(path)} {a.option_strings[0]} has no help"


def test_version_and_error_prefix(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert re.fullmatch(r"cdrpr \S+\n", capsys.readouterr().out)
    code, _, err = _main(capsys, "ik", "--pose", "1")
    assert code == 2 and err == "cdrpr: error: ik: argument --pose: expected 6 arguments\n"
    code, _, err = _main(capsys, "bench", "tension", "--seed", "x")
    assert code == 2 and err.startswith("cdrpr: error: bench tension: argument --seed:")


def test_exponent_notation_is_accepted_and_json_has_one_style(capsys) -> None:
    code, out, _ = _main(capsys, "ik", "--pose", "1.5e-05", "-2.5e-05", "-1.19", "-1e-06",
                         "0", "3e-07")
    assert code == 0
    lengths = json.loads(out)["lengths"]
    assert out == jsonout.dumps({"lengths": lengths}) + "\n"
    assert out.count("\n") == 3                       # the eight lengths on one line
    code, out, _ = _main(capsys, "fk", "--lengths", *map(str, lengths))
    assert code == 0
    pose = json.loads(out)["pose"]
    assert abs(pose[0] - 1.5e-05) < 1e-9 and abs(pose[1] + 2.5e-05) < 1e-9
    for argv in (["trajectory", "sway"], ["can-map"]):
        code, out, _ = _main(capsys, *argv)
        assert code == 0
        doc = json.loads(out)
        assert out == jsonout.dumps(doc) + "\n"
        digits = [len(re.sub(r"[^0-9]", "", m.split("e")[0]).strip("0"))
                  for m in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", out)]
        assert max(digits) <= jsonout.SIGNIFICANT_DIGITS


def test_json_rounding_and_layout() -> None:
    assert jsonout.clean(6.8e-34) == 0.0 and jsonout.clean(-1e-13) == 0.0
    assert jsonout.clean(0.1 + 0.2) == 0.3 and jsonout.clean(1.5e-05) == 1.5e-05
    assert jsonout.clean(float("nan")) is None
    assert jsonout.dumps({"a": [1.0, 2.5], "b": {"c": None}, "d": [{"e": 1}], "f": []}) == (
        '{\n  "a": [1.0, 2.5],\n  "b": {\n    "c": null\n  },\n  "d": [\n    {\n'
        '      "e": 1\n    }\n  ],\n  "f": []\n}')


def test_every_help_page_renders_and_fits_a_screen() -> None:
    for path, item in _parsers():
        if not isinstance(item, str):
            assert len(item.format_help().splitlines()) < 80, path
