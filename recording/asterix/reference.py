"""Reference decoding with libasterix (slow, ~6,000 records/s): the yardstick of the fast path.

:func:`reference_decode` splits the data blocks itself (one ``RawDatablock.parse_single`` per block:
libasterix's ``RawDatablock.parse`` recurses once per block and overflows Python's stack on large
inputs), parses each block strictly with ``Spec.cv_uap.parse`` and reads the same fields as
:mod:`recording.asterix.extract` through libasterix's item accessors and ``as_quantity`` conversions.
Its output has the shape of the fast path's (``fields`` dicts of ``(n,)`` arrays with -1 / nan for
absent values, plus the byte position of each record), so the two can be compared record by record.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from recording.asterix.extract import FIELDS
from recording.asterix.specs import spec_class

_FLOAT = {
    "tod",
    "rho_nm",
    "theta_deg",
    "fl",
    "sector_deg",
    "rotation_s",
    "height_m",
    "lat_deg",
    "lon_deg",
    "coll_range_nm",
    "coll_azimuth_deg",
    "t_position",
    "t_reception",
    "t_transmission",
    "lat_hr_deg",
    "lon_hr_deg",
    "x_m",
    "y_m",
    "gh_ft",
}


@dataclass
class ReferenceResult:
    """Per category edition: fields and record positions; per rejected block its offset and reason."""

    fields: dict[tuple[int, str], dict[str, np.ndarray]]
    positions: dict[tuple[int, str], np.ndarray]
    rejected: list[tuple[int, int, str]]  # (block offset, category, libasterix's reason)
    blocks: list[tuple[int, int]]  # (offset, length) of every data block found


def _g(item, *names):
    """Nested ``get_item`` through a libasterix item; None where a level is absent."""
    v = item
    for n in names:
        if v is None:
            return None
        v = v.variation.get_item(n)
    return v


def _u(item, *names) -> int:
    v = _g(item, *names)
    return -1 if v is None else int(v.as_uint())


def _q(item, unit: str, *names) -> float:
    v = _g(item, *names)
    return float("nan") if v is None else float(v.variation.content.as_quantity(unit))


def _ref048(r) -> dict:
    i010, i020, i040, i070, i090 = (r.get_item(k) for k in ("010", "020", "040", "070", "090"))
    return {
        "sac": _u(i010, "SAC"),
        "sic": _u(i010, "SIC"),
        "tod": _q(r.get_item("140"), "s"),
        "typ": _u(i020, "TYP"),
        "sim": _u(i020, "SIM"),
        "rdp": _u(i020, "RDP"),
        "spi": _u(i020, "SPI"),
        "rab": _u(i020, "RAB"),
        "tst": _u(i020, "TST"),
        "rho_nm": _q(i040, "NM", "RHO"),
        "theta_deg": _q(i040, "°", "THETA"),
        "m3a": -1 if i070 is None else int(i070.variation.get_item("MODE3A").variation.content.as_string(), 8),
        "m3a_v": _u(i070, "V"),
        "m3a_g": _u(i070, "G"),
        "m3a_l": _u(i070, "L"),
        "fl": _q(i090, "FL", "FL"),
        "fl_v": _u(i090, "V"),
        "fl_g": _u(i090, "G"),
        "address": _u(r.get_item("220")),
        "track_number": _u(r.get_item("161"), "TRN"),
    }


def _ref034(r) -> dict:
    i010, i050, i120, i090 = (r.get_item(k) for k in ("010", "050", "120", "090"))
    sub = lambda name: -1 if i050 is None else int(i050.variation.get_item(name) is not None)
    return {
        "sac": _u(i010, "SAC"),
        "sic": _u(i010, "SIC"),
        "msg_type": _u(r.get_item("000")),
        "tod": _q(r.get_item("030"), "s"),
        "sector_deg": _q(r.get_item("020"), "°"),
        "rotation_s": _q(r.get_item("041"), "s"),
        "cfg_psr": sub("PSR"),
        "cfg_ssr": sub("SSR"),
        "cfg_mds": sub("MDS"),
        "cfg_nogo": _u(i050, "COM", "NOGO") if i050 is not None else -1,
        "height_m": _q(i120, "m", "HGT"),
        "lat_deg": _q(i120, "°", "LAT"),
        "lon_deg": _q(i120, "°", "LON"),
        "coll_range_nm": _q(i090, "NM", "RNG"),
        "coll_azimuth_deg": _q(i090, "°", "AZM"),
    }


def _ref021_v2(r) -> dict:
    i010, i040, i130, i131, i090 = (r.get_item(k) for k in ("010", "040", "130", "131", "090"))
    return {
        "sac": _u(i010, "SAC"),
        "sic": _u(i010, "SIC"),
        "atp": _u(i040, "ATP"),
        "sim": _u(i040, "SIM"),
        "tst": _u(i040, "TST"),
        "track_number": _u(r.get_item("161"), "TRNUM"),
        "t_position": _q(r.get_item("071"), "s"),
        "t_reception": _q(r.get_item("073"), "s"),
        "t_transmission": _q(r.get_item("077"), "s"),
        "tod": float("nan"),
        "address": _u(r.get_item("080")),
        "lat_deg": _q(i130, "°", "LAT"),
        "lon_deg": _q(i130, "°", "LON"),
        "lat_hr_deg": _q(i131, "°", "LAT"),
        "lon_hr_deg": _q(i131, "°", "LON"),
        "fl": _q(r.get_item("145"), "FL"),
        "nic": _u(i090, "NUCPNIC"),
        "nacp": _u(i090, "NACP"),
        "pa": -1,
        "gh_ft": _q(r.get_item("140"), "ft"),
    }


def _ref021_v0(r) -> dict:
    i010, i040, i130, i090 = (r.get_item(k) for k in ("010", "040", "130", "090"))
    nan = float("nan")
    return {
        "sac": _u(i010, "SAC"),
        "sic": _u(i010, "SIC"),
        "atp": _u(i040, "ATP"),
        "sim": _u(i040, "SIM"),
        "tst": _u(i040, "TST"),
        "track_number": -1,
        "t_position": nan,
        "t_reception": nan,
        "t_transmission": nan,
        "tod": _q(r.get_item("030"), "s"),
        "address": _u(r.get_item("080")),
        "lat_deg": _q(i130, "°", "LAT"),
        "lon_deg": _q(i130, "°", "LON"),
        "lat_hr_deg": nan,
        "lon_hr_deg": nan,
        "fl": _q(r.get_item("145"), "FL"),
        "nic": -1,
        "nacp": -1,
        "pa": -1 if i090 is None else int(round(_q(i090, "", "PA"))),
        "gh_ft": _q(r.get_item("140"), "ft"),
    }


def _ref020(r) -> dict:
    i010, i020, i041, i042, i070, i090 = (r.get_item(k) for k in ("010", "020", "041", "042", "070", "090"))
    return {
        "sac": _u(i010, "SAC"),
        "sic": _u(i010, "SIC"),
        "ssr": _u(i020, "SSR"),
        "ms": _u(i020, "MS"),
        "sim": _u(i020, "SIM"),
        "tst": _u(i020, "TST"),
        "tod": _q(r.get_item("140"), "s"),
        "lat_deg": _q(i041, "°", "LAT"),
        "lon_deg": _q(i041, "°", "LON"),
        "x_m": _q(i042, "m", "X"),
        "y_m": _q(i042, "m", "Y"),
        "m3a": -1 if i070 is None else int(i070.variation.get_item("MODE3A").variation.content.as_string(), 8),
        "m3a_v": _u(i070, "V"),
        "m3a_g": _u(i070, "G"),
        "m3a_l": _u(i070, "L"),
        "fl": _q(i090, "FL", "FL"),
        "fl_v": _u(i090, "V"),
        "fl_g": _u(i090, "G"),
        "address": _u(r.get_item("220")),
        "track_number": _u(r.get_item("161"), "TRN"),
        "gh_ft": _q(r.get_item("105"), "ft"),
    }


REFERENCE: dict[tuple[int, str], Callable[..., dict]] = {
    (48, "1.32"): _ref048,
    (34, "1.29"): _ref034,
    (21, "2.7"): _ref021_v2,
    (21, "0.26"): _ref021_v0,
    (21, "0.23"): _ref021_v0,
    (20, "1.10"): _ref020,
}


def iter_blocks(data: bytes) -> Iterable[tuple[int, bytes | None, str]]:
    """``(offset, block bytes, "")`` per data block of ``data`` via libasterix's ``parse_single``;
    ``(offset, None, reason)`` and stop at the first framing error."""
    from asterix.base import Bits, RawDatablock

    o = 0
    while o < len(data):
        res = RawDatablock.parse_single(Bits.from_bytes(data[o:]))
        if isinstance(res, ValueError):
            yield o, None, str(res)
            return
        db, _rest = res
        n = db.get_length()
        yield o, data[o : o + n], ""
        o += n


def reference_decode(segments: Iterable[tuple[int, bytes]], editions: dict[int, str]) -> ReferenceResult:
    """Decode ``(offset, datagram)`` pairs with libasterix for the categories of ``editions``."""
    from asterix.base import Bits, RawDatablock

    rows: dict[tuple[int, str], list[dict]] = {}
    pos: dict[tuple[int, str], list[int]] = {}
    rejected: list[tuple[int, int, str]] = []
    blocks: list[tuple[int, int]] = []
    for seg_off, data in segments:
        for o, block, reason in iter_blocks(data):
            if block is None:
                rejected.append((seg_off + o, -1, reason))
                break
            blocks.append((seg_off + o, len(block)))
            cat = block[0]
            if cat not in editions:
                continue
            key = (cat, editions[cat])
            spec = spec_class(*key)
            db = RawDatablock.parse_single(Bits.from_bytes(block))[0]
            records = spec.cv_uap.parse(db.get_raw_records())
            if isinstance(records, ValueError):
                rejected.append((seg_off + o, cat, str(records)))
                continue
            p = seg_off + o + 3
            for r in records:
                rows.setdefault(key, []).append(REFERENCE[key](r))
                pos.setdefault(key, []).append(p)
                p += len(r.unparse().to_bytes())
    fields = {}
    for key, lst in rows.items():
        names = FIELDS[key[0]].keys()
        fields[key] = {n: np.array([d[n] for d in lst], dtype=np.float64 if n in _FLOAT else np.int64) for n in names}
    return ReferenceResult(
        fields=fields,
        positions={k: np.asarray(v, dtype=np.int64) for k, v in pos.items()},
        rejected=rejected,
        blocks=blocks,
    )
