"""Screenshots and load time of a report page in headless Chromium (docs/images/ and the size figures).

``python -m tests.htmlreport.make_screenshots REPORT.html [--out-prefix docs/images/report_paper]
[--sections summary,sensors,...]``: opens the page from its file:// URL, prints the file size and the load
time (navigation start to the end of the load event, median of ``--repeat`` fresh loads), and with
``--out-prefix`` writes ``PREFIX_desktop.png`` (1920×1080) and ``PREFIX_laptop.png`` (1366×768) of the
page top, plus one desktop shot per named section.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from tests.htmlreport.cdp import Browser


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("page", type=Path)
    ap.add_argument("--out-prefix", type=Path)
    ap.add_argument("--sections", default="")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    url = args.page.resolve().as_uri()
    times = []
    for _ in range(args.repeat):
        with Browser() as b:
            times.append(b.open(url))
    print(
        f"{args.page}: {args.page.stat().st_size / 1e6:.2f} MB, load {statistics.median(times):.2f} s "
        f"(median of {len(times)}: {', '.join(f'{t:.2f}' for t in times)})"
    )
    if args.out_prefix is None:
        return 0
    with Browser() as b:
        for name, (w, h) in (("desktop", (1920, 1080)), ("laptop", (1366, 768))):
            b.open(url, w, h)
            b.screenshot(f"{args.out_prefix}_{name}.png", w, h)
        for sid in [s for s in args.sections.split(",") if s]:
            b.open(url, 1920, 1080)
            b.evaluate(
                f"window.scrollTo(0, document.getElementById('{sid}').getBoundingClientRect().top "
                f"+ window.scrollY - 40)"
            )
            b.screenshot(f"{args.out_prefix}_{sid}.png", 1920, 1080)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
