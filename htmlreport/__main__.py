"""``python -m htmlreport REPORT.json [--figures FIGURES.json] --out REPORT.html``.

Or ``python -m htmlreport --recording DIR --out REPORT.html [--json REPORT.json] [--figures-out F.json]``:
estimate the recording directory's biases and write the page with its figure data.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from htmlreport import render_report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m htmlreport", description=__doc__.split("\n")[0])
    ap.add_argument("report", nargs="?", type=Path, help="report JSON")
    ap.add_argument("--figures", type=Path, help="figure data JSON (estimator.figures.figure_data)")
    ap.add_argument("--recording", type=Path, help="recording directory: estimate it first")
    ap.add_argument("--options", help="estimation options as JSON (with --recording)")
    ap.add_argument("--json", type=Path, help="also write the report JSON here (with --recording)")
    ap.add_argument("--figures-out", type=Path, help="also write the figure data here (with --recording)")
    ap.add_argument("--out", "-o", type=Path, required=True, help="HTML file to write")
    args = ap.parse_args(argv)
    if (args.report is None) == (args.recording is None):
        ap.error("give either REPORT.json or --recording DIR")
    if args.recording is not None:
        from estimator.figures import run_with_figures
        from recording import RecordingError, load_recording_dir

        try:
            rec = load_recording_dir(args.recording)
        except RecordingError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        report, figures = run_with_figures(rec, json.loads(args.options) if args.options else None)
        if args.json:
            args.json.write_text(json.dumps(report))
        if args.figures_out:
            args.figures_out.write_text(json.dumps(figures))
    else:
        loaded = []
        for path in (args.report, args.figures):
            try:
                loaded.append(json.loads(path.read_text(encoding="utf-8")) if path is not None else None)
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                print(f"error: {path}: {exc}", file=sys.stderr)
                return 2
        report, figures = loaded
        if not isinstance(report, dict) or not (figures is None or isinstance(figures, dict)):
            print(f"error: {args.report if not isinstance(report, dict) else args.figures}: not a JSON object",
                  file=sys.stderr)
            return 2
    args.out.write_text(render_report(report, figures), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
