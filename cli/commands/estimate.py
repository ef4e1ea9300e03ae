"""``atcbias estimate``: run the estimator on a recording directory, no server needed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer


def estimate_command(
    recording_dir: Path = typer.Argument(..., exists=True, file_okay=False, help="directory with sensors.json and tables"),
    out: Optional[Path] = typer.Option(None, "--out", help="write the report JSON here"),
    truth: Optional[Path] = typer.Option(None, "--truth", help="truth JSON (default: RECORDING_DIR/truth.json if present)"),
    corrected: Optional[Path] = typer.Option(None, "--corrected", help="write corrected tables into this directory"),
    options: Optional[str] = typer.Option(None, "--options", help='estimation options as JSON, e.g. \'{"iterations": 4}\''),
) -> None:
    """Estimate the biases of a recording and print a table like the paper's Table 1."""
    import estimator
    from cli.display import format_bias_table
    from recording import RecordingError, load_recording_dir, write_table

    try:
        rec = load_recording_dir(recording_dir)
    except RecordingError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2)
    try:
        opts = estimator.EstimationOptions.from_dict(json.loads(options) if options else None)
    except (ValueError, TypeError) as exc:
        typer.echo(f"error: --options: {exc}", err=True)
        raise typer.Exit(2)

    def progress(stage: str, fraction: float) -> None:
        typer.echo(f"  {stage:<14}{100 * fraction:5.0f}%", err=True)

    # the one composition of the stages that the workers run too (estimator.pipeline)
    outcome = estimator.run(rec, opts, progress=progress, corrected=corrected is not None)
    data = outcome.report.to_json()
    if outcome.association is not None:
        typer.echo(outcome.association.summary(), err=True)
    if out is not None:
        out.write_text(json.dumps(data, indent=2))
    truth_path = truth or (recording_dir / "truth.json")
    truth_json = json.loads(truth_path.read_text()) if truth_path.exists() else None
    typer.echo(format_bias_table(data, truth_json))
    if corrected is not None:
        corrected.mkdir(parents=True, exist_ok=True)
        for table, columns in (outcome.corrected or {}).items():
            write_table(getattr(outcome.recording, table), corrected / f"{table}_corrected.csv", fmt="csv",
                        extra_columns=columns)


def register(app: typer.Typer) -> None:
    app.command("estimate")(estimate_command)
