"""Conventions of the ``atcbias`` command line (docs/cli.md): --version, --json and --out - (machine output
alone on stdout), choices and exit codes in --help, ``atcbias options``, ``atcbias check``, where outputs were
written, the table's ADS-B/WAM rows, time reference and truth columns, and user errors as one clear line with
exit status 2 and no traceback."""

from __future__ import annotations

import json
import shutil
from importlib import metadata
from pathlib import Path

import pytest
from typer.testing import CliRunner

from api.options import option_table
from cli.conventions import EXIT_CODES
from cli.display import format_bias_table
from cli.main import app, version

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args))


@pytest.fixture(scope="module")
def small_report(small_dir, tmp_path_factory):
    """``estimate --json`` on the small (radar-only) recording: (result, report JSON, output dir)."""
    out = tmp_path_factory.mktemp("cli")
    r = run("estimate", str(small_dir), "--json", "--corrected", str(out / "corrected"), "--format", "parquet")
    assert r.exit_code == 0, r.stderr
    return r, json.loads(r.stdout), out


def test_version_and_help():
    r = run("--version")
    assert r.exit_code == 0
    assert r.stdout.strip() == f"atcbias {version()}"
    try:
        assert version() == metadata.version("atc-bias-estimator")
    except metadata.PackageNotFoundError:
        assert version().startswith("unknown")
    top = run("--help").stdout
    for code in EXIT_CODES:
        assert f"{code} {EXIT_CODES[code].split()[0]}" in " ".join(top.split())
    assert "options" in top and "check" in top
    est = " ".join(run("estimate", "--help").stdout.split())
    assert "csv|csv.gz|parquet" in est and "--json" in est and "Exit codes" in est


def test_options_lists_every_option_with_its_default():
    r = run("options", "--json")
    assert r.exit_code == 0
    assert json.loads(r.stdout) == option_table()
    text = run("options").stdout
    for row in option_table():
        assert f"{row['name']}  ({row['type']}, default {json.dumps(row['default'])}" in text


def test_estimate_json_is_the_report_alone_on_stdout(small_report, small_dir):
    r, report, out = small_report
    assert {"schema_version", "sensors", "targets", "cells", "diagnostics"} <= set(report)
    assert "Range noise and range bias" in r.stderr and "Range noise" not in r.stdout
    assert f"wrote corrected radar: {out / 'corrected' / 'radar_corrected.parquet'}" in r.stderr
    assert (out / "corrected" / "radar_corrected.parquet").stat().st_size > 0
    dash = run("estimate", str(small_dir), "--out", "-")
    assert dash.exit_code == 0
    again = json.loads(dash.stdout)
    assert [s["range_bias_m"]["estimate"] for s in again["sensors"]] == [
        s["range_bias_m"]["estimate"] for s in report["sensors"]
    ]


def test_estimate_says_where_the_report_went(small_dir, tmp_path):
    target = tmp_path / "sub" / "report.json"
    r = run("estimate", str(small_dir), "--out", str(target))
    assert r.exit_code == 0, r.stderr
    assert f"wrote report: {target}" in r.stderr
    assert json.loads(target.read_text())["sensors"]
    assert "Range noise and range bias" in r.stdout and "true bias" in r.stdout  # truth.json is there


def test_table_truth_columns_and_time_reference(small_report, small_dir):
    _, report, _ = small_report
    truth = json.loads((small_dir / "truth.json").read_text())
    plain = format_bias_table(report)
    assert "true bias" not in plain and "[" not in plain.split("All radar terms")[1]
    assert "Time reference: mean radar channel time bias = 0" in plain
    assert "true bias" in format_bias_table(report, truth)


def _accuracy_block(plots: int, scale: float) -> dict:
    keys = ("range_m", "azimuth_deg", "along_track_m", "across_track_m")
    return {
        "plots": plots,
        **{k: {"mean": scale * (i + 1), "rms": abs(scale) * 10 * (i + 1)} for i, k in enumerate(keys)},
    }


def test_table_shows_the_accuracy_against_both_references(small_report):
    """Mean/RMS before and after correction per radar channel against the fused reference and ADS-B (azimuth in
    mdeg); a radar-only recording says that no plot has an ADS-B reference."""
    _, report, _ = small_report
    text = format_bias_table(report)
    lines = text.splitlines()
    radar = [s for s in report["sensors"] if s["channel"] in ("psr", "ssr", "modes")]
    for s in radar:
        label = f"{s['sensor']}-{s['channel']}"
        after = s["accuracy"]["after_correction"]
        line = next(x for x in lines if x.startswith(label) and " fused  after " in x)
        assert f"{after['plots']} " in line and f"/{after['range_m']['rms']:.1f}" in line
        assert f"/{after['azimuth_deg']['rms'] * 1e3:.1f}" in line
        assert s["accuracy"]["adsb_reference"] == {"plots": 0, "before_correction": None, "after_correction": None}
        assert f"{label:<12}ADS-B  no plot with an ADS-B reference" in lines
    row = {
        "sensor": "R1",
        "channel": "modes",
        "accuracy": {
            "before_correction": _accuracy_block(900, 1.0),
            "after_correction": _accuracy_block(900, 0.1),
            "adsb_reference": {
                "plots": 400,
                "before_correction": _accuracy_block(400, 2.0),
                "after_correction": _accuracy_block(400, -0.5),
            },
        },
    }
    text = format_bias_table({"sensors": [row], "targets": [], "cells": []})
    before = next(x for x in text.splitlines() if x.startswith("R1-modes") and "ADS-B  before" in x)
    after = next(x for x in text.splitlines() if x.startswith("R1-modes") and "ADS-B  after" in x)
    assert before.split() == [
        "R1-modes",
        "ADS-B",
        "before",
        "400",
        "2.0/20.0",
        "4000.0/40000.0",
        "6.0/60.0",
        "8.0/80.0",
    ]
    assert after.split()[4:] == ["-0.5/5.0", "-1000.0/10000.0", "-1.5/15.0", "-2.0/20.0"]


def test_table_shows_adsb_as_the_reference_and_wam_terms():
    term = {
        "estimate": 0.0123,
        "sigma": 0.002,
        "ci95": [0.008, 0.016],
        "crlb_sigma": 0.0015,
        "observable": True,
        "reference": False,
    }
    reference = {**term, "estimate": 0.0, "sigma": 0.0, "ci95": [0.0, 0.0], "crlb_sigma": 0.0, "reference": True}
    report = {
        "sensors": [
            {
                "sensor": "ADSB",
                "channel": "adsb",
                "plots": 10,
                "targets": 2,
                "plots_used": 9,
                "time_bias_s": reference,
                "noise_scale": 1.1,
            },
            {
                "sensor": "WAM",
                "channel": "wam",
                "plots": 20,
                "targets": 2,
                "plots_used": 18,
                "time_bias_s": term,
                "noise_m": 21.5,
            },
        ],
        "targets": [{"target": "T1", "adsb_time_bias_s": {**term, "estimate": 0.3}}],
        "cells": [
            {
                "sensor": "WAM",
                "cell": [0, 1],
                "center_lat_deg": 1.0,
                "center_lon_deg": 2.0,
                "plots": 5,
                "x_bias_m": {**term, "estimate": 4.0},
                "y_bias_m": {**term, "estimate": -2.0},
            }
        ],
        "diagnostics": {"time_reference": "fleet-mean ADS-B latency = 0 (GPS time)"},
        "recording": {"span_utc": ["2026-12-04T08:00:00Z", "2026-12-04T09:00:00Z"]},
    }
    text = format_bias_table(report)
    adsb = next(line for line in text.splitlines() if line.startswith("ADSB-adsb"))
    wam = next(line for line in text.splitlines() if line.startswith("WAM-wam"))
    assert "reference (0)" in adsb and "1.10 × NACp σ" in adsb
    assert "12.30±2.00" in wam and "21.5 m per axis" in wam
    assert "Time reference: fleet-mean ADS-B latency = 0 (GPS time)" in text
    assert "Recording 2026-12-04T08:00:00Z to 2026-12-04T09:00:00Z" in text
    assert "ADS-B time bias per aircraft (ms): 1 of 1 observable; mean 300.00" in text
    assert "WAM cells x_bias_m (m): 1 of 1 observable; mean 4.00" in text


def _no_traceback(r) -> None:
    assert "Traceback" not in r.output and "Traceback" not in (r.stderr or "")
    assert r.exception is None or isinstance(r.exception, SystemExit)


def test_a_recording_without_radar_is_a_clear_user_error(full_dir, tmp_path):
    rec = tmp_path / "adsb-only"
    rec.mkdir()
    for p in full_dir.iterdir():
        if not p.name.startswith(("radar", "truth")):
            shutil.copy(p, rec / p.name)
    for command in ("estimate", "check"):
        r = run(command, str(rec))
        assert r.exit_code == 2, (command, r.output)
        _no_traceback(r)
        last = r.stderr.strip().splitlines()[-1]
        assert last.startswith("error: the recording has no radar plots") and "radar table" in last
        assert "has no data in any file" in r.output  # the ingest warnings name the radars without data
    assert "Range noise" not in r.stdout


@pytest.mark.parametrize(
    "options,fragment",
    [
        ("{not json", "not valid JSON"),
        ('{"iteratons": 3}', "unknown option(s): iteratons"),
        ('{"iterations": 0}', "iterations"),
    ],
)
def test_bad_options_are_a_clear_user_error(small_dir, options, fragment):
    r = run("estimate", str(small_dir), "--options", options)
    assert r.exit_code == 2
    _no_traceback(r)
    assert r.stderr.startswith("error: --options") and fragment in r.stderr


@pytest.mark.parametrize(
    "content,fragment",
    [
        (None, "no such file"),
        ("{not json", "not valid JSON"),
        ("[1, 2]", "a truth file is a JSON object, not list"),
        ('{"sensors": [{"sensor": "RA"}]}', "sensors[0] has no channel"),
        ('{"targets": 3}', "targets must be a list"),
    ],
)
def test_a_missing_or_bad_truth_file_is_a_clear_user_error_before_any_estimate(small_dir, tmp_path, content, fragment):
    truth = tmp_path / "truth.json"
    if content is not None:
        truth.write_text(content)
    r = run("estimate", str(small_dir), "--truth", str(truth))
    assert r.exit_code == 2, r.output
    _no_traceback(r)
    assert r.stderr.startswith("error: ") and fragment in r.stderr and str(truth) in r.stderr
    assert "radar pass" not in r.stderr  # refused before the estimate ran


def test_check_names_the_sac_sic_of_a_misconfigured_radar(tmp_path):
    rec = tmp_path / "ast"
    assert run("simulate", str(rec), "--preset", "small", "--format", "asterix", "--seed", "1").exit_code == 0
    sensors = json.loads((rec / "sensors.json").read_text())
    right = sensors["sensors"][1]["sic"]
    sensors["sensors"][1]["sic"] = right + 1
    (rec / "sensors.json").write_text(json.dumps(sensors))
    r = run("check", str(rec), "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["usable"] and sensors["sensors"][1]["id"] not in summary["rows_per_sensor"]["radar"]
    kinds = {w["kind"] for w in summary["warnings"]}
    assert {"sensor_without_data", "unmatched_sac_sic"} <= kinds
    sac = sensors["sensors"][1]["sac"]
    assert any(w.get("sic") == right and w.get("sac") == sac for w in summary["warnings"])
    text = run("check", str(rec)).stdout
    assert f"{sac}/{right}" in text and "the estimator can use this recording" in text


def test_exit_codes_are_documented():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "cli.md").read_text()
    for code, meaning in EXIT_CODES.items():
        assert f"| {code} | {meaning} |" in doc


def test_table_names_the_height_model_when_it_is_not_the_convention():
    base = {"sensors": [], "targets": [], "cells": [], "diagnostics": {}}
    param = {"estimate": 1020.5, "sigma": 4.8, "observable": False, "source": "adsb_wam"}
    physical = {
        **base,
        "atmosphere": {
            "mode": "auto",
            "used": "estimate",
            "model": "physical",
            "qnh_hpa": param,
            "temperature_deviation_k": {**param, "estimate": 12.25, "sigma": 0.25, "observable": True},
            "geoid_undulation_m": {**param, "estimate": 0.0, "sigma": 40.0},
        },
    }
    text = format_bias_table(physical)
    assert "Heights: estimate atmosphere, dT 12.25 ± 0.25 K (adsb_wam), QNH 1020.50 ± 4.8 hPa" in text
    convention = {**base, "atmosphere": {**physical["atmosphere"], "model": "convention"}}
    assert "Heights:" not in format_bias_table(convention)
