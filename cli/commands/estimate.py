"""``atcbias estimate``: run the estimator on a recording directory, no server needed.

Output: the bias tables (:func:`cli.display.format_bias_table`) on stdout; progress, the ingest summary (what
each file gave, warnings such as a sensor without data) and where outputs went on stderr. With ``--json`` (or
``--out -``) stdout carries the report JSON alone and the tables go to stderr. Exit codes: :data:`cli.conventions.
EXIT_CODES` (2 for anything the user can fix: an invalid recording or options, a recording the estimator
cannot use, corrected tables that ``--format asterix`` cannot carry).
"""

from __future__ import annotations

import enum
import json
import sys
from pathlib import Path
from typing import Any, Literal

import typer

from cli.conventions import EPILOG, fail


class CorrectedFormat(enum.StrEnum):
    csv = "csv"
    csv_gz = "csv.gz"
    parquet = "parquet"
    asterix = "asterix"
    """The corrected values as ASTERIX (``<table>_corrected.ast``: recording.asterix.corrected)."""


TABLE_FORMATS: dict[CorrectedFormat, Literal["csv", "csv.gz", "parquet"]] = {
    CorrectedFormat.csv: "csv",
    CorrectedFormat.csv_gz: "csv.gz",
    CorrectedFormat.parquet: "parquet",
}
"""The formats :func:`recording.write_table` writes."""


def check_asterix_sensors(rec: Any) -> str | None:
    """Why the corrected tables of ``rec`` cannot be written as ASTERIX whatever the estimates (a sensor with
    rows but without sac/sic, a rotation period beyond I034/041), or None; checked before estimating."""
    import numpy as np

    from recording.asterix.corrected import NotEncodable, check_sensors

    try:
        for table in ("radar", "adsb", "wam"):
            rows = getattr(rec, table)
            if rows is not None and len(rows):
                check_sensors(rec.setup, table, np.unique(rows.sensor).tolist())
    except NotEncodable as exc:
        return f"{exc}; or write the corrected tables as csv, csv.gz or parquet"
    return None


def write_corrected(outcome: Any, directory: Path, fmt: CorrectedFormat) -> tuple[list[str], list[str]]:
    """Write the corrected tables of ``outcome`` into ``directory`` as ``<table>_corrected.<suffix>``; returns the
    "corrected <table>: <path>" lines and why a table could not be written as ASTERIX (the other tables are
    written all the same)."""
    from recording import write_table
    from recording.asterix.corrected import NotEncodable, TableSource, write_corrected_asterix

    directory.mkdir(parents=True, exist_ok=True)
    written, errors = [], []
    for table, columns in (outcome.corrected or {}).items():
        rows = getattr(outcome.recording, table)
        if fmt is CorrectedFormat.asterix:
            try:
                source = TableSource(table, rows, columns)
                path = write_corrected_asterix(source, outcome.recording.setup, directory / f"{table}_corrected.ast")
            except NotEncodable as exc:
                errors.append(str(exc))
                continue
        else:
            name = TABLE_FORMATS[fmt]
            path = write_table(rows, directory / f"{table}_corrected.{name}", fmt=name, extra_columns=columns)
        written.append(f"corrected {table}: {path}")
    return written, errors


def unusable(tables: dict[str, int]) -> str | None:
    """Why the estimator cannot run on a recording with these table counts, or None (it needs radar plots)."""
    if tables.get("radar"):
        return None
    have = ", ".join(f"{name}: {n} rows" for name, n in tables.items() if n) or "no rows at all"
    return (
        f"the recording has no radar plots ({have}). The estimator needs a radar table (CSV/Parquet with "
        "range_m and azimuth_deg, or ASTERIX CAT048) of the radars in sensors.json; ADS-B and WAM are estimated "
        "against the radar trajectories and cannot be used alone. If the radars are in an ASTERIX file, check "
        "their sac/sic in sensors.json against the warnings above"
    )


TRUTH_KEYS = {"sensors": ("sensor", "channel"), "targets": ("target",), "cells": ("sensor", "cell")}
"""Lists of a truth file that the table reads, and the keys each of their entries must have."""


def read_truth(path: Path) -> dict[str, Any]:
    """The truth JSON at ``path`` (the simulator's ``truth.json``), checked for what the table reads; raises
    ``ValueError`` naming the file and the first thing that is wrong."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot be read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a truth file is a JSON object, not {type(data).__name__}")
    for name, keys in TRUTH_KEYS.items():
        entries = data.get(name, [])
        if not isinstance(entries, list):
            raise ValueError(f"{path}: {name} must be a list")
        for i, entry in enumerate(entries):
            missing = [k for k in keys if not isinstance(entry, dict) or k not in entry]
            if missing:
                raise ValueError(f"{path}: {name}[{i}] has no {', '.join(missing)}")
    return data


def estimate_command(
    recording_dir: Path = typer.Argument(
        ..., exists=True, file_okay=False, help="directory with sensors.json and the measurement files"
    ),
    out: Path | None = typer.Option(None, "--out", help="write the report JSON here ('-': to stdout)"),
    truth: Path | None = typer.Option(
        None, "--truth", help="truth JSON (default: RECORDING_DIR/truth.json if present)"
    ),
    corrected: Path | None = typer.Option(None, "--corrected", help="write the corrected tables into this directory"),
    corrected_format: CorrectedFormat = typer.Option(
        CorrectedFormat.csv,
        "--format",
        help="format of the corrected tables (asterix: the corrected values as CAT048+CAT034, CAT021, CAT020; "
        "needs every sensor's sac/sic in sensors.json)",
    ),
    options: str | None = typer.Option(
        None, "--options", help="estimation options as JSON, e.g. '{\"iterations\": 4}' (atcbias options lists them)"
    ),
    as_json: bool = typer.Option(False, "--json", help="the report JSON on stdout, everything else on stderr"),
    html: Path | None = typer.Option(None, "--html", help="write the self-contained HTML report here"),
    figures_out: Path | None = typer.Option(
        None, "--figures", help="write the HTML report's figure data (JSON) here, for `atcbias report` later"
    ),
) -> None:
    """Estimate the biases of a recording and print a table like the paper's Table 1."""
    import estimator
    from api.options import OptionsError, validate_options
    from cli.display import format_bias_table
    from recording import RecordingError, load_recording_dir_with_summary

    machine = as_json or str(out) == "-"

    def info(text: str) -> None:
        typer.echo(text, err=True)

    try:
        opts = estimator.EstimationOptions.from_dict(validate_options(json.loads(options) if options else None))
    except json.JSONDecodeError as exc:
        raise fail(f"--options is not valid JSON: {exc}") from None
    except OptionsError as exc:
        raise fail(f"--options: {exc.message}") from None
    if truth is not None and not truth.is_file():
        raise fail(f"--truth {truth}: no such file")
    truth_path = truth or (recording_dir / "truth.json")
    try:  # read before the estimate, so that a bad file costs no estimation time
        truth_json: dict[str, Any] | None = read_truth(truth_path) if truth_path.is_file() else None
    except ValueError as exc:
        raise fail(f"truth: {exc}") from None
    try:
        rec, ingest = load_recording_dir_with_summary(recording_dir)
    except RecordingError as exc:
        raise fail(str(exc)) from None
    described = ingest.describe()
    if described:
        info(described)
    problem = unusable(rec.table_counts())
    if not problem and corrected is not None and corrected_format is CorrectedFormat.asterix:
        problem = check_asterix_sensors(rec)
    if problem:
        raise fail(problem)

    def progress(stage: str, fraction: float, step: str) -> None:
        info(f"  {stage:<14}{100 * min(max(fraction, 0.0), 1.0):5.0f}%  {step}".rstrip())

    try:  # the one composition of the stages that the workers run too (estimator.pipeline)
        outcome = estimator.run(
            rec,
            opts,
            progress=progress,
            corrected=corrected is not None,
            figures=html is not None or figures_out is not None,
        )
    except ValueError as exc:  # the estimator's word on data it cannot use
        raise fail(f"the estimator cannot use this recording: {exc}") from None
    data = outcome.report.to_json()
    data["ingest"] = ingest.to_dict()
    if outcome.association is not None:
        info(outcome.association.summary())

    written: list[str] = []
    if out is not None and str(out) != "-":
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(data, indent=2))
        written.append(f"report: {out}")
    not_written: list[str] = []
    if corrected is not None:
        lines, not_written = write_corrected(outcome, corrected, corrected_format)
        written += lines
    if figures_out is not None:
        figures_out.parent.mkdir(parents=True, exist_ok=True)
        figures_out.write_text(json.dumps(outcome.figures))
        written.append(f"figure data: {figures_out}")
    if html is not None:
        from htmlreport import render_report

        html.parent.mkdir(parents=True, exist_ok=True)
        html.write_text(render_report(json.loads(json.dumps(data)), outcome.figures), encoding="utf-8")
        written.append(f"HTML report: {html}")
    table = format_bias_table(data, truth_json)
    if machine:
        info(table)
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
    else:
        typer.echo(table)
    for line in written:
        info(f"wrote {line}")
    if not_written:  # after the tables and the other outputs: the estimate is not lost
        raise fail("; ".join(not_written) + "; write the corrected tables as csv, csv.gz or parquet instead")


def report_command(
    report: Path = typer.Argument(..., exists=True, dir_okay=False, help="a report JSON written by --out"),
    html: Path = typer.Option(..., "--html", help="the HTML file to write"),
    figures: Path | None = typer.Option(
        None,
        "--figures",
        help="figure data written by `estimate --figures` (without it: the plots that need only the report)",
    ),
) -> None:
    """Render a saved report as one self-contained HTML page (opens with no network access)."""
    from htmlreport.__main__ import render_files

    error = render_files(report, figures, html)
    if error:
        raise fail(error)
    typer.echo(f"wrote HTML report: {html}", err=True)


def register(app: typer.Typer) -> None:
    app.command("estimate", epilog=EPILOG)(estimate_command)
    app.command("report", epilog=EPILOG)(report_command)
