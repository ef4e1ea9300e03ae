"""``atcbias check``: read a recording directory as ``estimate`` would and say what it holds, without
estimating: per file the records read, rows kept and what was skipped, the warnings (a sensor of sensors.json
without data, SAC/SIC codes in the data that no sensor claims), the rows per table and sensor, and whether the
estimator can use it. The quick loop for writing a sensors.json for one's own data."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from cli.conventions import EPILOG, fail


def check_command(
    recording_dir: Path = typer.Argument(
        ..., exists=True, file_okay=False, help="directory with sensors.json and the measurement files"
    ),
    as_json: bool = typer.Option(False, "--json", help="the summary as JSON on stdout"),
) -> None:
    """Check a recording directory (files, sensors, SAC/SIC matches) without estimating."""
    import numpy as np

    from cli.commands.estimate import unusable
    from recording import RecordingError, load_recording_dir_with_summary

    try:
        rec, ingest = load_recording_dir_with_summary(recording_dir)
    except RecordingError as exc:
        raise fail(str(exc)) from None
    rows: dict[str, dict[str, int]] = {}
    for kind in ("radar", "adsb", "wam"):
        table = getattr(rec, kind)
        if table is not None and len(table):
            names, counts = np.unique(table.sensor, return_counts=True)
            rows[kind] = {str(n): int(c) for n, c in zip(names, counts, strict=True)}
    problem = unusable(rec.table_counts())
    summary = {
        **ingest.to_dict(),
        "tables": rec.table_counts(),
        "rows_per_sensor": rows,
        "usable": problem is None,
        "problem": problem,
    }
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        text = ingest.describe()
        if text:
            typer.echo(text)
        for kind, per_sensor in rows.items():
            typer.echo(f"{kind}: " + ", ".join(f"{s} {n}" for s, n in per_sensor.items()))
        if problem is None:
            typer.echo("the estimator can use this recording: atcbias estimate " + str(recording_dir))
    if problem is not None:
        raise fail(problem)


def register(app: typer.Typer) -> None:
    app.command("check", epilog=EPILOG)(check_command)
