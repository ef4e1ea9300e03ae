"""The page in headless Chromium, opened from a file:// URL: no request beyond the file itself (and its
inline data: images), no console error or exception, every section laid out at desktop and laptop size,
sortable tables sort, print layout, and load time."""

from __future__ import annotations

import base64

import pytest

from tests.htmlreport.conftest import need_chromium

SECTIONS = ("summary", "sensors", "changes", "residuals", "map", "targets", "diagnostics")
SIZES = ((1920, 1080), (1366, 768))


@pytest.fixture(scope="module")
def browser():
    need_chromium()
    from tests.htmlreport.cdp import Browser

    with Browser() as b:
        yield b


@pytest.fixture(scope="module")
def page_file(page, tmp_path_factory):
    path = tmp_path_factory.mktemp("html") / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def open_page(browser, path, width=1920, height=1080) -> float:
    browser.events.clear()
    t = browser.open(path.as_uri(), width, height)
    browser.drain()
    return t


def problems(browser) -> list[str]:
    out = []
    for e in browser.events:
        m, p = e.get("method"), e.get("params", {})
        if m == "Runtime.exceptionThrown":
            out.append(f"exception: {p.get('exceptionDetails', {}).get('text')}")
        elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "warning", "assert"):
            out.append(f"console.{p['type']}: {p.get('args')}")
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") in ("error", "warning"):
            out.append(f"log: {p['entry'].get('text')}")
    return out


def test_no_network_and_no_errors(browser, page_file):
    load = open_page(browser, page_file)
    urls = [e["params"]["request"]["url"] for e in browser.events if e["method"] == "Network.requestWillBeSent"]
    assert urls and urls[0] == page_file.as_uri()
    assert all(u == page_file.as_uri() or u.startswith("data:image/png;base64,") for u in urls), [u[:60] for u in urls]
    failed = [e for e in browser.events if e["method"] == "Network.loadingFailed"]
    assert not failed
    assert problems(browser) == []
    assert load < 3.0


@pytest.mark.parametrize("width,height", SIZES)
def test_sections_laid_out(browser, page_file, width, height):
    open_page(browser, page_file, width, height)
    boxes = browser.evaluate(
        "Array.from(document.querySelectorAll('section')).map(function(s){"
        "var r=s.getBoundingClientRect();return [s.id, r.width, r.height];})"
    )
    assert [b[0] for b in boxes] == list(SECTIONS)
    for sid, w, h in boxes:
        assert h > 50 and 0 < w <= width, (sid, w, h)
    # every chart has a size and nothing is wider than the window
    charts = browser.evaluate(
        "Array.from(document.querySelectorAll('svg.chart')).map(function(s){"
        "var r=s.getBoundingClientRect();return [r.width, r.height, r.right];})"
    )
    assert charts and all(w > 0 and h > 0 for w, h, _ in charts)
    assert max(r for _, _, r in charts) <= width + 1
    assert browser.evaluate("document.documentElement.scrollWidth") <= width + 1
    # residual densities (images) and residuals plot by plot (point paths) are both drawn
    images = browser.evaluate(
        "Array.from(document.querySelectorAll('image.density')).map(function(i){"
        "var r=i.getBoundingClientRect();return r.width*r.height;})"
    )
    assert images and min(images) > 0
    assert browser.evaluate("document.querySelectorAll('path.pts').length") > 0


def test_sortable_table_sorts(browser, page_file, report):
    open_page(browser, page_file)
    col = browser.evaluate(
        "Array.from(document.querySelectorAll('table[data-table=targets] th'))"
        ".findIndex(function(th){return th.textContent==='plots';})"
    )
    assert col >= 0
    read = (
        f"Array.from(document.querySelectorAll('table[data-table=targets] tbody tr')).map(function(r){{"
        f"return [r.cells[0].textContent, Number(r.cells[{col}].getAttribute('data-value'))];}})"
    )
    browser.evaluate(f"document.querySelectorAll('table[data-table=targets] th')[{col}].click()")
    up = browser.evaluate(read)
    browser.evaluate(f"document.querySelectorAll('table[data-table=targets] th')[{col}].click()")
    down = browser.evaluate(read)
    plots = sorted(t["plots"] for t in report["targets"])
    assert [p for _, p in up] == plots
    assert [p for _, p in down] == plots[::-1]
    assert sorted(n for n, _ in up) == sorted(t["target"] for t in report["targets"])
    # a text column sorts as text, empty cells last
    browser.evaluate("document.querySelectorAll('table[data-table=targets] th')[1].click()")
    addresses = browser.evaluate(
        "Array.from(document.querySelectorAll('table[data-table=targets] tbody tr'))"
        ".map(function(r){return r.cells[1].getAttribute('data-value');})"
    )
    filled = [a for a in addresses if a]
    assert filled == sorted(filled) and addresses[: len(filled)] == filled


def test_print_layout(browser, page_file):
    open_page(browser, page_file)
    browser.page("Emulation.setEmulatedMedia", media="print")
    try:
        assert browser.evaluate("getComputedStyle(document.querySelector('nav.toc')).display") == "none"
        assert browser.evaluate("getComputedStyle(document.getElementById('sensors')).breakBefore") == "page"
    finally:
        browser.page("Emulation.setEmulatedMedia", media="")
    pdf = base64.b64decode(browser.page("Page.printToPDF", landscape=True, printBackground=True)["data"])
    assert pdf[:5] == b"%PDF-" and pdf.count(b"/Type /Page") - pdf.count(b"/Type /Pages") >= len(SECTIONS)
    # printing opens the folded boxes
    assert browser.evaluate("Array.from(document.querySelectorAll('details')).every(function(d){return d.open;})")


def test_json_only_page_opens_cleanly(browser, page_json_only, tmp_path):
    path = tmp_path / "json_only.html"
    path.write_text(page_json_only, encoding="utf-8")
    open_page(browser, path)
    assert problems(browser) == []
    ids = browser.evaluate("Array.from(document.querySelectorAll('section')).map(function(s){return s.id;})")
    assert ids == list(SECTIONS)


def test_history_page_in_the_browser(browser, history_page, tmp_path):
    """The sensor history page: nothing fetched but the file, no console error, every chart laid out within
    a laptop-size window, the alert's ring drawn."""
    path = tmp_path / "history.html"
    path.write_text(history_page, encoding="utf-8")
    open_page(browser, path, 1366, 768)
    urls = [e["params"]["request"]["url"] for e in browser.events if e["method"] == "Network.requestWillBeSent"]
    assert urls == [path.as_uri()]
    assert problems(browser) == []
    charts = browser.evaluate(
        "Array.from(document.querySelectorAll('svg.chart')).map(function(s){"
        "var r=s.getBoundingClientRect();return [r.width, r.height, r.right];})"
    )
    assert len(charts) == 3 and all(w > 0 and h > 0 and r <= 1367 for w, h, r in charts)
    rings = browser.evaluate(
        "Array.from(document.querySelectorAll('circle.alert-ring')).map(function(c){"
        "var r=c.getBoundingClientRect();return [r.width, c.parentNode.getAttribute('data-job')];})"
    )
    assert [(w > 10, job) for w, job in rings] == [(True, "job3")]
