"""``python -m htmlreport REPORT.json [--figures FIGURES.json] --out REPORT.html``: render a saved report.

(``atcbias estimate DIR --html REPORT.html`` estimates and renders in one go; ``atcbias report`` renders.)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from htmlreport import render_report


def render_files(report_path: Path, figures_path: Path | None, out: Path) -> str | None:
    """Render ``report_path`` (and ``figures_path``) into ``out``; returns an error message or None."""
    loaded = []
    for path in (report_path, figures_path):
        try:
            loaded.append(json.loads(path.read_text(encoding="utf-8")) if path is not None else None)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return f"{path}: {exc}"
    report, figures = loaded
    if not isinstance(report, dict) or not (figures is None or isinstance(figures, dict)):
        return f"{report_path if not isinstance(report, dict) else figures_path}: not a JSON object"
    out.write_text(render_report(report, figures), encoding="utf-8")
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m htmlreport", description=__doc__.split("\n")[0])
    ap.add_argument("report", type=Path, help="report JSON")
    ap.add_argument("--figures", type=Path, help="figure data JSON (estimator.figures.figure_data)")
    ap.add_argument("--out", "-o", type=Path, required=True, help="HTML file to write")
    args = ap.parse_args(argv)
    error = render_files(args.report, args.figures, args.out)
    if error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
