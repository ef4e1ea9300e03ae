"""Text tables of a bias report (the CLI's and the demo's output).

:func:`format_bias_table` prints, from the report JSON (docs/report.md): the recording's span and the time
reference, the paper's Table 1 (range noise and range bias per radar channel), every radar term, the accuracy of
each radar channel (mean/RMS of radar plot − fused reference and − ADS-B, before and after correction), the ADS-B
and WAM sensor rows (the ADS-B time bias is the time reference: shown as such), summaries of the per-aircraft ADS-B
time biases, the WAM cells and the transponder delays. Columns of true values appear only with a truth
(the simulator's ``truth.json``).
"""

from __future__ import annotations

import math
from typing import Any

from estimator.results import Z95

TERM_UNITS = {
    "range_bias_m": ("range bias", "m", 1.0),
    "range_gain": ("gain", "ppm", 1e6),
    "azimuth_bias_deg": ("az bias", "mdeg", 1e3),
    "eccentricity_sin_deg": ("ecc sin", "mdeg", 1e3),
    "eccentricity_cos_deg": ("ecc cos", "mdeg", 1e3),
    "time_bias_s": ("time bias", "ms", 1e3),
}
"""Radar terms as the table shows them: heading, display unit, factor from the report's unit."""

RADAR_CHANNELS = ("psr", "ssr", "modes")


def _truth_index(truth: dict | None) -> dict[tuple[str, str], dict]:
    if not truth:
        return {}
    return {(s["sensor"], s["channel"]): s for s in truth.get("sensors", [])}


def _fmt(v: float | None, fmt: str, width: int) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return " " * (width - 1) + "-"
    return fmt.format(v)


def _observable(term: dict[str, Any]) -> bool:
    return bool(term.get("observable", True))


def _term_text(term: dict[str, Any], scale: float, true: float | None) -> str:
    if term.get("reference"):
        return "reference (0)"
    est, sig = term.get("estimate"), term.get("sigma")
    txt = "-" if est is None else f"{est * scale:.2f}±{(sig or 0.0) * scale:.2f}"
    if true is not None:
        txt += f" [{true * scale:.2f}]"
    return txt + ("" if _observable(term) else "*")


def _label(row: dict[str, Any]) -> str:
    return f"{row['sensor']}-{row['channel']}"


def _header(report: dict[str, Any]) -> list[str]:
    lines = []
    span = (report.get("recording") or {}).get("span_utc")
    if span:
        lines.append(f"Recording {span[0]} to {span[1]} (UTC)")
    ref = (report.get("diagnostics") or {}).get("time_reference")
    if ref:
        lines.append(f"Time reference: {ref} (time biases are relative to it)")
    atm = report.get("atmosphere") or {}
    if atm.get("model") == "physical":
        parts = []
        for key, label, unit in (
            ("temperature_deviation_k", "dT", "K"),
            ("qnh_hpa", "QNH", "hPa"),
            ("geoid_undulation_m", "geoid", "m"),
        ):
            p = atm.get(key) or {}
            if p.get("estimate") is None:
                continue
            sig = f" ± {p['sigma']:.2g}" if p.get("sigma") is not None else ""
            parts.append(f"{label} {p['estimate']:.2f}{sig} {unit} ({p.get('source')})")
        lines.append(f"Heights: {atm.get('used')} atmosphere, " + ", ".join(parts))
    return lines


def _range_table(radar: list[dict[str, Any]], tv: dict) -> list[str]:
    truth = bool(tv)
    head = (
        f"{'sensor':<12}"
        + (f"{'noise':>8}" if truth else "")
        + f"{'est.noise':>10}"
        + (f"{'true bias':>11}" if truth else "")
        + f"{'estimate':>10}{'95% band':>11}{'crlb σ':>9}  obs"
    )
    lines = ["Range noise and range bias (m)", head]
    for s in radar:
        t = tv.get((s["sensor"], s["channel"]), {})
        rb = s.get("range_bias_m") or {}
        sigma = rb.get("sigma")
        line = f"{_label(s):<12}"
        if truth:
            line += _fmt(t.get("noise", {}).get("range_m"), "{:8.1f}", 8)
        line += _fmt((s.get("noise") or {}).get("range_m"), "{:10.2f}", 10)
        if truth:
            line += _fmt(t.get("range_bias_m"), "{:11.2f}", 11)
        line += (
            _fmt(rb.get("estimate"), "{:10.2f}", 10)
            + _fmt(Z95 * sigma if sigma is not None else None, "  ±{:8.1f}", 11)
            + _fmt(rb.get("crlb_sigma"), "{:9.2f}", 9)
            + f"  {'yes' if _observable(rb) else 'NO'}"
        )
        lines.append(line)
    return lines


def _terms_table(radar: list[dict[str, Any]], tv: dict) -> list[str]:
    width = 26 if tv else 18
    lines = [
        "All radar terms: estimate ± 1σ" + (" [true]" if tv else "") + "  (* not observable: prior-sized)",
        f"{'sensor':<12}" + "".join(f"{name + ' ' + unit:>{width}}" for name, unit, _ in TERM_UNITS.values()),
    ]
    for s in radar:
        t = tv.get((s["sensor"], s["channel"]), {})
        cells = []
        for k, (_, _, scale) in TERM_UNITS.items():
            term = s.get(k)
            cells.append(
                f"{'-':>{width}}" if term is None else f"{_term_text(term, scale, t.get(k) if tv else None):>{width}}"
            )
        lines.append(f"{_label(s):<12}" + "".join(cells))
    return lines


ACCURACY_COLUMNS = (
    ("range_m", "range m", 1.0),
    ("azimuth_deg", "az mdeg", 1e3),
    ("along_track_m", "along m", 1.0),
    ("across_track_m", "across m", 1.0),
)
"""Residuals of the accuracy table: report key, heading, factor from the report's unit."""


def _accuracy_lines(label: str, reference: str, blocks: dict[str, Any]) -> list[str]:
    lines = []
    for phase in ("before_correction", "after_correction"):
        a = blocks.get(phase)
        if not isinstance(a, dict):
            continue
        cells = "".join(
            f"{(a.get(key) or {}).get('mean', 0.0) * f:>7.1f}/{(a.get(key) or {}).get('rms', 0.0) * f:<7.1f}"
            for key, _, f in ACCURACY_COLUMNS
        )
        lines.append(f"{label:<12}{reference:<7}{phase.split('_')[0]:<8}{a.get('plots', 0):>7} {cells}".rstrip())
    return lines


def _accuracy_table(radar: list[dict[str, Any]]) -> list[str]:
    """Per radar channel: radar plot − fused reference and − ADS-B, mean/RMS before and after correction."""
    rows: list[str] = []
    for s in radar:
        acc = s.get("accuracy")
        if not isinstance(acc, dict):
            continue
        rows += _accuracy_lines(_label(s), "fused", acc)
        adsb = acc.get("adsb_reference")
        if isinstance(adsb, dict):
            rows += _accuracy_lines(_label(s), "ADS-B", adsb) or [
                f"{_label(s):<12}{'ADS-B':<7}no plot with an ADS-B reference"
            ]
    if not rows:
        return []
    head = (
        f"{'sensor':<12}{'ref':<7}{'phase':<8}{'plots':>7} "
        + "".join(f"{name:^15}" for _, name, _ in ACCURACY_COLUMNS).rstrip()
    )
    title = "Accuracy: radar plot − reference, mean/RMS (fused: the track of all sensors; ADS-B: the aircraft's own)"
    return [title, head, *rows]


def _adsb_wam_table(rows: list[dict[str, Any]], tv: dict) -> list[str]:
    lines = [
        "ADS-B and WAM sensors: time bias (ms) ± 1σ" + (" [true]" if tv else ""),
        f"{'sensor':<12}{'reports':>9}{'used':>9}{'time bias ms':>26}  noise",
    ]
    for s in rows:
        t = tv.get((s["sensor"], s["channel"]), {})
        term = s.get("time_bias_s") or {}
        noise = (
            f"{s['noise_scale']:.2f} × NACp σ"
            if s.get("noise_scale") is not None
            else f"{s['noise_m']:.1f} m per axis"
            if s.get("noise_m") is not None
            else "-"
        )
        lines.append(
            f"{_label(s):<12}{s.get('plots', 0):>9}{s.get('plots_used') or 0:>9}"
            f"{_term_text(term, 1e3, t.get('time_bias_s') if tv and not term.get('reference') else None):>26}"
            f"  {noise}"
        )
    return lines


def _spread(values: list[float]) -> str:
    if not values:
        return "-"
    mean = sum(values) / len(values)
    rms = math.sqrt(sum(v * v for v in values) / len(values))
    return f"mean {mean:.2f}, rms {rms:.2f}"


def _summaries(report: dict[str, Any], truth: dict | None) -> list[str]:
    lines: list[str] = []
    targets = report.get("targets", [])
    true_targets = {t["target"]: t for t in (truth or {}).get("targets", [])}
    adsb = [t for t in targets if "adsb_time_bias_s" in t]
    if adsb:
        obs = [
            t for t in adsb if _observable(t["adsb_time_bias_s"]) and t["adsb_time_bias_s"].get("estimate") is not None
        ]
        est = [1e3 * t["adsb_time_bias_s"]["estimate"] for t in obs]
        line = f"ADS-B time bias per aircraft (ms): {len(obs)} of {len(adsb)} observable; {_spread(est)}"
        err = [
            1e3 * (t["adsb_time_bias_s"]["estimate"] - true_targets[t["target"]]["adsb_time_bias_s"])
            for t in obs
            if (true_targets.get(t["target"]) or {}).get("adsb_time_bias_s") is not None
        ]
        if err:
            line += f"; error vs truth {_spread(err)}"
        lines.append(line)
    cells = report.get("cells", [])
    if cells:
        true_cells = {(c["sensor"], tuple(c["cell"])): c for c in (truth or {}).get("cells", [])}
        for axis in ("x_bias_m", "y_bias_m"):
            obs = [c for c in cells if _observable(c[axis]) and c[axis].get("estimate") is not None]
            line = (
                f"WAM cells {axis} (m): {len(obs)} of {len(cells)} observable; "
                f"{_spread([c[axis]['estimate'] for c in obs])}"
            )
            err = [
                c[axis]["estimate"] - true_cells[(c["sensor"], tuple(c["cell"]))][axis]
                for c in obs
                if (c["sensor"], tuple(c["cell"])) in true_cells
            ]
            if err:
                line += f"; error vs truth {_spread(err)}"
            lines.append(line)
    if targets:
        n_obs = sum(
            1
            for t in targets
            for k in ("ssr_transponder_delay_m", "modes_transponder_delay_m")
            if k in t and _observable(t[k])
        )
        lines.append(f"{len(targets)} aircraft, {n_obs} observable transponder delays")
    return lines


def format_bias_table(report: dict[str, Any], truth: dict[str, Any] | None = None) -> str:
    """The report as text tables (module docstring). ``report``: the report JSON (``sensors``, ``targets``,
    ``cells``, ``recording``, ``diagnostics``); ``truth``: the simulator's truth JSON, or None."""
    tv = _truth_index(truth)
    radar = [s for s in report["sensors"] if s["channel"] in RADAR_CHANNELS]
    others = [s for s in report["sensors"] if s["channel"] not in RADAR_CHANNELS]
    blocks = [_header(report)]
    if radar:
        blocks += [_range_table(radar, tv), _terms_table(radar, tv), _accuracy_table(radar)]
    if others:
        blocks.append(_adsb_wam_table(others, tv))
    blocks.append(_summaries(report, truth))
    return "\n\n".join("\n".join(b) for b in blocks if b)
