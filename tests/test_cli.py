"""The command line: simulate → estimate, report JSON against the simulator's truth, corrected tables, a clear
error for bad files, and the base install (no [service] extra) running the estimator and the CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from estimator.types import RADAR_TERMS

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]

MAX_Z = 4.0
"""Every observable radar term of the seeded run lies within this many of its sigmas of the truth (the seed-3
run's largest |z| is about 3, the Mode S range bias; with honest sigmas |z| > 4 has probability 6e-5)."""

SERVICE_PACKAGES = (
    "fastapi",
    "starlette",
    "uvicorn",
    "python_multipart",
    "celery",
    "kombu",
    "redis",
    "sqlalchemy",
    "alembic",
    "psycopg",
    "httpx",
    "pydantic_settings",
    "boto3",
    "botocore",
)
"""Top-level modules of the [service] and [s3] extras."""


def test_simulate_then_estimate(tmp_path):
    rec_dir = tmp_path / "rec"
    r = runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small_full", "--seed", "3"])
    assert r.exit_code == 0, r.output
    out = tmp_path / "report.json"
    corrected = tmp_path / "corrected"
    r = runner.invoke(app, ["estimate", str(rec_dir), "--out", str(out), "--corrected", str(corrected)])
    assert r.exit_code == 0, r.output
    assert "Range noise and range bias" in r.output
    report = json.loads(out.read_text())
    truth = json.loads((rec_dir / "truth.json").read_text())
    true_terms = {(s["sensor"], s["channel"]): s for s in truth["sensors"]}
    radar_rows = [s for s in report["sensors"] if s["channel"] in ("psr", "ssr", "modes")]
    assert {(s["sensor"], s["channel"]) for s in radar_rows} == {
        key for key in true_terms if key[1] in ("psr", "ssr", "modes")
    }
    checked = 0
    for s in radar_rows:
        for name in RADAR_TERMS:
            term = s[name]
            assert term["crlb_sigma"] > 0 or term.get("observable") is False
            if term.get("observable", True):
                z = (term["estimate"] - true_terms[(s["sensor"], s["channel"])][name]) / term["sigma"]
                assert abs(z) <= MAX_Z, (s["sensor"], s["channel"], name, term, z)
                checked += 1
    assert checked >= 4 * len(radar_rows)  # at least range, azimuth and eccentricity biases of each channel
    assert report["cells"] and any("adsb_time_bias_s" in t for t in report["targets"])
    header = (corrected / "radar_corrected.csv").read_text().splitlines()[0].split(",")
    assert {"range_m", "range_m_corrected", "azimuth_deg_corrected", "time_corrected"} <= set(header)
    assert (corrected / "adsb_corrected.csv").exists() and (corrected / "wam_corrected.csv").exists()


def test_estimate_names_the_bad_file_row_and_column(tmp_path):
    rec_dir = tmp_path / "rec"
    assert runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small", "--seed", "1"]).exit_code == 0
    lines = (rec_dir / "radar.csv").read_text().splitlines()
    cols = lines[0].split(",")
    k = cols.index("azimuth_deg")
    row = lines[5].split(",")
    row[k] = "400.0"
    lines[5] = ",".join(row)
    (rec_dir / "radar.csv").write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["estimate", str(rec_dir)])
    assert r.exit_code == 2
    assert "radar.csv" in r.output and "row 5" in r.output and "azimuth_deg" in r.output
    assert "Range noise" not in r.output  # the run stops before any estimation


@pytest.mark.parametrize("date", ["9999-12-31", "0001-01-01"])
def test_a_date_at_the_end_of_the_calendar_is_a_clear_input_error(tmp_path, date):
    """The time check's window (date +- 2 days) overflowed there: a traceback instead of the file and key."""
    rec_dir = tmp_path / "rec"
    assert runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small", "--seed", "1"]).exit_code == 0
    doc = json.loads((rec_dir / "sensors.json").read_text())
    doc["date"] = date
    (rec_dir / "sensors.json").write_text(json.dumps(doc))
    for command in ("check", "estimate"):
        r = runner.invoke(app, [command, str(rec_dir)])
        assert r.exit_code == 2, (command, r.output)
        assert "sensors.json, column date: " in r.output and "between 1970-01-01 and 2099-12-31" in r.output
        assert date in r.output and "Traceback" not in r.output


def _python(code: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600, env=env)


def test_the_estimator_imports_nothing_of_the_service(tmp_path):
    r = _python(
        "import json, sys, estimator, simulator, recording\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {SERVICE_PACKAGES!r})))",
        tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == []


BLOCK_SERVICE = f"""
import importlib.abc, sys
class NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {SERVICE_PACKAGES!r}:
            raise ModuleNotFoundError("No module named " + repr(name), name=name)
sys.meta_path.insert(0, NotInstalled())
from cli.main import app
"""
"""Python code run before the CLI: every module of the service extras fails to import, as when not installed."""


def test_the_cli_simulates_and_estimates_without_the_service_extra(tmp_path):
    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return _python(BLOCK_SERVICE + f"app({list(args)!r})\n", tmp_path)

    r = cli("simulate", "rec", "--preset", "small", "--seed", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    r = cli("estimate", "rec", "--out", "report.json")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Range noise and range bias" in r.stdout
    sensors = json.loads((tmp_path / "rec" / "sensors.json").read_text())
    report = json.loads((tmp_path / "report.json").read_text())
    assert {s["sensor"] for s in report["sensors"]} == {s["id"] for s in sensors["sensors"]}
    for command in (("db", "upgrade"), ("keys", "list"), ("api",), ("serve",)):  # the blocker works; said in a line
        r = cli(*command)
        assert r.returncode == 2, (command, r.stderr)
        assert r.stderr.startswith("error: this command needs the [service] extra"), (command, r.stderr)
        assert "pip install 'atc-bias-estimator[service]'" in r.stderr and "Traceback" not in r.stderr


def test_a_database_that_does_not_answer_is_one_error_line(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ATCBIAS_DATABASE_URL": "postgresql+psycopg://nobody@127.0.0.1:1/x"}
    for command in (("db", "upgrade"), ("keys", "list"), ("keys", "create", "ops")):
        r = subprocess.run(
            [sys.executable, "-m", "cli.main", *command], cwd=tmp_path, capture_output=True, text=True, env=env
        )
        assert r.returncode == 1, (command, r.stderr)
        assert r.stderr.startswith("error: the database does not answer (ATCBIAS_DATABASE_URL)"), r.stderr
        assert "127.0.0.1" in r.stderr and "Traceback" not in r.stderr


# --------------------------------------------------------------------------------------------------
# estimate --corrected DIR --format asterix
# --------------------------------------------------------------------------------------------------


def test_estimate_writes_the_corrected_tables_as_asterix(tmp_path):
    """The corrected values as ASTERIX, within half an LSB of the same run's Parquet tables (time 1/256 s,
    range 1852/512 m, azimuth 360/2^17 deg, WAM I020/041 90/2^25 deg)."""
    import numpy as np
    import pyarrow.parquet as pq

    from recording import load_sensors
    from recording.asterix import read_asterix_result

    rec_dir = tmp_path / "rec"
    assert runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small_full", "--seed", "3"]).exit_code == 0
    for fmt in ("asterix", "parquet"):
        args = ["estimate", str(rec_dir), "--corrected", str(tmp_path / fmt), "--format", fmt]
        r = runner.invoke(app, [*args, "--options", '{"iterations": 1}'])
        assert r.exit_code == 0, r.output
        if fmt == "asterix":
            for kind in ("radar", "adsb", "wam"):
                assert f"wrote corrected {kind}: {tmp_path / fmt / f'{kind}_corrected.ast'}" in r.output
    setup = load_sensors(rec_dir / "sensors.json")
    for kind in ("radar", "adsb", "wam"):
        want = pq.read_table(tmp_path / "parquet" / f"{kind}_corrected.parquet")
        order = np.argsort(want.column("time_corrected").to_numpy(), kind="stable")
        column = {c: want.column(c).to_numpy(zero_copy_only=False)[order] for c in want.column_names}
        result = read_asterix_result(tmp_path / "asterix" / f"{kind}_corrected.ast", setup)
        assert result.summary.skipped_total == 0 and not result.summary.unmatched
        got = getattr(result, kind)
        assert len(got) == want.num_rows
        assert np.max(np.abs(got.time - column["time_corrected"])) <= 1 / 256 + 1e-9
        assert np.array_equal(got.sensor, column["sensor"].astype(str))
        if kind == "radar":
            assert np.max(np.abs(got.range_m - column["range_m_corrected"])) <= 1852 / 512 + 1e-9
            d_az = (got.azimuth_deg - column["azimuth_deg_corrected"] + 180.0) % 360.0 - 180.0
            assert np.max(np.abs(d_az)) <= 360 / 2**17 + 1e-12
        if kind == "wam":
            assert np.max(np.abs(got.lat_deg - column["lat_deg_corrected"])) <= 90 / 2**25 + 1e-12
            assert np.max(np.abs(got.lon_deg - column["lon_deg_corrected"])) <= 90 / 2**25 + 1e-12


def _without_rb_sac_sic(rec_dir: Path) -> None:
    config = json.loads((rec_dir / "sensors.json").read_text())
    rb = next(s for s in config["sensors"] if s["id"] == "RB")
    del rb["sac"], rb["sic"]
    (rec_dir / "sensors.json").write_text(json.dumps(config))


def _with_a_far_plot(rec_dir: Path) -> None:
    """One RA plot (no track label) at 480 km, 259 NM: beyond I048/040 once corrected, found after estimating."""
    lines = (rec_dir / "radar.csv").read_text().splitlines()
    header = lines[0].split(",")
    k = next(i for i, ln in enumerate(lines) if i > 10 and ln.split(",")[header.index("sensor")] == "RA")
    cells = lines[k].split(",")
    cells[header.index("range_m")], cells[header.index("track")] = "480000.0", ""
    lines[k] = ",".join(cells)
    (rec_dir / "radar.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "spoil,fragment,estimated",
    [
        (_without_rb_sac_sic, ["sensor RB: no sac/sic in sensors.json"], False),
        (_with_a_far_plot, ["sensor RA, row ", ", column range_m_corrected: ", " NM) is outside [0, 256) NM"], True),
    ],
    ids=["no-sac-sic", "range-beyond-256-nm"],
)
def test_asterix_that_cannot_be_written_is_a_clear_user_error(tmp_path, spoil, fragment, estimated):
    rec_dir = tmp_path / "rec"
    assert runner.invoke(app, ["simulate", str(rec_dir), "--preset", "small", "--seed", "1"]).exit_code == 0
    spoil(rec_dir)
    args = ["estimate", str(rec_dir), "--corrected", str(tmp_path / "c"), "--format", "asterix"]
    r = runner.invoke(app, [*args, "--options", '{"iterations": 1}'])
    assert r.exit_code == 2, r.output
    error = next(line for line in r.output.splitlines() if line.startswith("error: "))
    assert error.startswith("error: the corrected radar table cannot be written as ASTERIX: "), error
    assert all(f in error for f in fragment), error
    assert "csv, csv.gz or parquet" in r.output and "Traceback" not in r.output
    assert isinstance(r.exception, SystemExit)  # typer.Exit(2), not an uncaught error
    assert ("Range noise" in r.output) == estimated  # a missing sac/sic stops the run before any estimation
    assert not (tmp_path / "c" / "radar_corrected.ast").exists()
