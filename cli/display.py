"""Text tables of a bias report (the CLI's and the demo's output)."""

from __future__ import annotations

from typing import Any

from estimator.results import Z95

TERM_UNITS = {
    "range_bias_m": ("range bias", "m", 1.0, "{:9.2f}"),
    "range_gain": ("gain", "ppm", 1e6, "{:9.2f}"),
    "azimuth_bias_deg": ("az bias", "mdeg", 1e3, "{:9.2f}"),
    "eccentricity_sin_deg": ("ecc sin", "mdeg", 1e3, "{:9.2f}"),
    "eccentricity_cos_deg": ("ecc cos", "mdeg", 1e3, "{:9.2f}"),
    "time_bias_s": ("time bias", "ms", 1e3, "{:9.1f}"),
}


def _truth_index(truth: dict | None) -> dict[tuple[str, str], dict]:
    if not truth:
        return {}
    return {(s["sensor"], s["channel"]): s for s in truth.get("sensors", [])}


def format_bias_table(report: dict[str, Any], truth: dict[str, Any] | None = None) -> str:
    """Paper Table 1 shaped summary (noise, range bias with 95% band) and every term per channel.

    ``report``: the contract report JSON (``sensors`` list); ``truth``: the simulator's truth JSON.
    """
    tv = _truth_index(truth)
    lines = []
    head = (f"{'sensor':<10}{'noise':>8}{'est.noise':>10}{'range bias':>12}{'estimate':>10}{'95% band':>10}"
            f"{'crlb σ':>9}  obs")
    lines.append("Range noise and range bias (m)")
    lines.append(head)
    for s in report["sensors"]:
        if "range_bias_m" not in s:
            continue
        t = tv.get((s["sensor"], s["channel"]), {})
        rb = s["range_bias_m"]
        true_noise = t.get("noise", {}).get("range_m")
        lines.append(
            f"{s['sensor'] + '-' + s['channel']:<10}"
            f"{_fmt(true_noise, '{:8.1f}', 8)}{_fmt(s.get('noise', {}).get('range_m'), '{:10.2f}', 10)}"
            f"{_fmt(t.get('range_bias_m'), '{:12.2f}', 12)}{_fmt(rb['estimate'], '{:10.2f}', 10)}"
            f"{_fmt(Z95 * rb['sigma'] if rb.get('sigma') is not None else None, '  ±{:7.1f}', 10)}"
            f"{_fmt(rb.get('crlb_sigma'), '{:9.2f}', 9)}  {'yes' if rb.get('observable', True) else 'NO'}")
    lines.append("")
    lines.append("All terms: estimate ± 1σ" + (" [true]" if tv else "") + "  (unobservable terms marked *)")
    cols = [k for k in TERM_UNITS]
    lines.append(f"{'sensor':<10}" + "".join(f"{TERM_UNITS[k][0] + ' ' + TERM_UNITS[k][1]:>26}" for k in cols))
    for s in report["sensors"]:
        if "range_bias_m" not in s:
            continue
        t = tv.get((s["sensor"], s["channel"]), {})
        cells = []
        for k in cols:
            term = s.get(k)
            if term is None:
                cells.append(f"{'-':>26}")
                continue
            _, _, scale, _ = TERM_UNITS[k]
            txt = f"{term['estimate'] * scale:.2f}±{term['sigma'] * scale:.2f}"
            if k in t and t[k] is not None:
                txt += f" [{t[k] * scale:.2f}]"
            if not term.get("observable", True):
                txt += "*"
            cells.append(f"{txt:>26}")
        lines.append(f"{s['sensor'] + '-' + s['channel']:<10}" + "".join(cells))
    targets = report.get("targets", [])
    if targets:
        n_obs = sum(1 for t in targets for k in ("ssr_transponder_delay_m", "modes_transponder_delay_m")
                    if k in t and t[k].get("observable", True))
        lines.append("")
        lines.append(f"{len(targets)} aircraft, {n_obs} observable transponder delays")
    return "\n".join(lines)


def _fmt(v: float | None, fmt: str, width: int) -> str:
    if v is None:
        return " " * (width - 1) + "-"
    return fmt.format(v)
