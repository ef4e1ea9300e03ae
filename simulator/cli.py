"""``atcbias simulate``: write a simulated recording and its truth to a directory.

``atcbias simulate OUT_DIR [--preset paper|small|full|small_full|paper_day|full_day] [--seed N]
[--format csv|csv.gz|parquet] [--no-noise] [--no-labels] [--clutter RATE]`` writes ``OUT_DIR/sensors.json``,
the radar, adsb and wam tables present (through ``recording.write_recording``) and ``OUT_DIR/truth.json``
(format in :mod:`simulator.truth`), then prints a one-line summary. With ``--no-labels`` the tables' ``track``
columns are empty and the true aircraft of every row goes to ``OUT_DIR/truth/truth_labels.csv`` (columns
``table,row,target``; row = 0-based data row of that table file, target ``""`` for clutter). It lies in a
subdirectory so that ``recording.load_recording_dir(OUT_DIR)`` does not take it for a measurement table.

Output formats are looked up in :data:`FORMAT_WRITERS` (name → ``writer(recording, out_dir)`` returning
the path(s) written); adding a format is one entry there, e.g.
``FORMAT_WRITERS["asterix"] = lambda rec, d: recording.asterix.write_asterix(rec, d)``.
``sensors.json`` and ``truth.json`` are written for every format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer

from estimator.types import Recording
from simulator.presets import PRESETS

TRUTH_FILENAME = "truth.json"
SENSORS_FILENAME = "sensors.json"
TRUTH_LABELS_PATH = Path("truth") / "truth_labels.csv"
"""Where unlabelled simulations keep the true aircraft of each row, relative to the output directory."""


def _write_table_format(fmt: str) -> Callable[[Recording, Path], object]:
    def write(recording: Recording, out_dir: Path) -> object:
        from recording import write_recording

        return write_recording(recording, out_dir, fmt)

    return write


def _write_asterix(recording: Recording, out_dir: Path) -> object:
    from recording.asterix import write_asterix

    return write_asterix(recording, out_dir)


FORMAT_WRITERS: dict[str, Callable[[Recording, Path], object]] = {
    "csv": _write_table_format("csv"),
    "csv.gz": _write_table_format("csv.gz"),
    "parquet": _write_table_format("parquet"),
    "asterix": _write_asterix,
}
"""Measurement-table writers by ``--format`` name: ``writer(recording, out_dir)``."""


def write_truth_labels(result, path: Path) -> Path:
    """Write ``result.truth_labels`` as CSV ``table,row,target`` (tables in the order radar, adsb, wam)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write("table,row,target\n")
        for table in ("radar", "adsb", "wam"):
            labels = result.truth_labels.get(table)
            if labels is None:
                continue
            f.writelines(f"{table},{i},{t}\n" for i, t in enumerate(labels.tolist()))
    return path


def write_simulation(result, out_dir: Path, fmt: str) -> list[Path]:
    """Write sensors.json, the measurement tables in ``fmt`` and truth.json (plus truth/truth_labels.csv when
    the recording carries no track labels); returns the paths written."""
    from recording.sensors import write_sensors_json

    if fmt not in FORMAT_WRITERS:
        raise ValueError(f"unknown format {fmt!r}; choose one of {sorted(FORMAT_WRITERS)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [Path(write_sensors_json(result.recording.setup, out_dir / SENSORS_FILENAME))]
    written = FORMAT_WRITERS[fmt](result.recording, out_dir)
    if isinstance(written, (str, Path)):
        written = [written]
    for p in written or ():
        if Path(p) not in paths:
            paths.append(Path(p))
    truth_path = out_dir / TRUTH_FILENAME
    truth_path.write_text(result.truth.to_json() + "\n", encoding="utf-8")
    paths.append(truth_path)
    if not getattr(result, "labelled", True):
        paths.append(write_truth_labels(result, out_dir / TRUTH_LABELS_PATH))
    return paths


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    def simulate_command(
        out_dir: Path = typer.Argument(..., help="Directory to write sensors.json, the tables and truth.json"),
        preset: str = typer.Option("paper", "--preset", help=f"Scenario preset: {' | '.join(PRESETS)}"),
        seed: int = typer.Option(1, "--seed", help="Random seed (same seed, same output)"),
        fmt: str = typer.Option("csv", "--format", help=f"Table format: {' | '.join(FORMAT_WRITERS)}"),
        no_noise: bool = typer.Option(False, "--no-noise", help="Noise-free plots (biases and delays only)"),
        no_labels: bool = typer.Option(
            False, "--no-labels", help="Empty track columns; true labels in truth/truth_labels.csv"
        ),
        clutter: Optional[float] = typer.Option(
            None, "--clutter", min=0.0, help="False PSR plots per scan (default: the preset's)"
        ),
    ) -> None:
        """Simulate traffic (radar, ADS-B, WAM) with known biases and write it as a recording plus truth.json."""
        from simulator.core import simulate

        if preset not in PRESETS:
            raise typer.BadParameter(
                f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}", param_hint="--preset"
            )
        if fmt not in FORMAT_WRITERS:
            raise typer.BadParameter(
                f"unknown format {fmt!r}; choose one of {', '.join(FORMAT_WRITERS)}", param_hint="--format"
            )
        result = simulate(preset, seed=seed, noise=not no_noise, labels=not no_labels, clutter=clutter)
        write_simulation(result, out_dir, fmt)
        typer.echo(f"{result.summary()} -> {out_dir}")
