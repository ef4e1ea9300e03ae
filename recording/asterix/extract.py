"""Vectorised interpretation of the extracted ASTERIX items (the fast path's value decoding).

Input: the byte buffer and, per record, the start offset of each extracted item (``-1`` where absent),
as produced by :func:`recording.asterix.walker.walk_records`. Output: a dict of ``(n,)`` arrays, the
*fields* of the category. Integer fields are int64 with ``-1`` where absent, quantities float64 with
``nan``. Quantities are ``raw * LSB`` with the LSBs of the standard (all are binary fractions times
180 or 360, so the product is exact and equals libasterix's ``as_quantity``):

==============  =====================  ==========================================
time of day     1/128 s                I048/140, I034/030, I021/071-077, I020/140
range (RHO)     1/256 NM               I048/040
azimuth         360/2^16 deg           I048/040
flight level    1/4 FL (signed)        I048/090 (14 bit), I020/090, I021/145 (16 bit)
WGS-84          180/2^23, 180/2^25,    I021/130 (2.x; 0.23), I021/130 (0.24-0.26),
                180/2^30 deg           I020/041 (180/2^25), I021/131 (180/2^30)
Cartesian       1/2 m                  I020/042
geometric       6.25 ft (signed)       I021/140, I020/105 (kept in ft, as libasterix
height                                 gives it; the tables convert to metres)
==============  =====================  ==========================================

The field names and meanings are listed in :data:`FIELDS`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

NM_M = 1852.0
FT_M = 0.3048

FIELDS: dict[int, dict[str, str]] = {
    48: {
        "sac": "I048/010 SAC",
        "sic": "I048/010 SIC",
        "tod": "I048/140 time of day [s]",
        "typ": "I048/020 TYP",
        "sim": "I048/020 SIM",
        "rdp": "I048/020 RDP",
        "spi": "I048/020 SPI",
        "rab": "I048/020 RAB",
        "tst": "I048/020 TST (first extent; -1 if absent)",
        "rho_nm": "I048/040 RHO [NM]",
        "theta_deg": "I048/040 THETA [deg]",
        "m3a": "I048/070 Mode 3/A code (12 bit)",
        "m3a_v": "I048/070 V",
        "m3a_g": "I048/070 G",
        "m3a_l": "I048/070 L",
        "fl": "I048/090 flight level [FL]",
        "fl_v": "I048/090 V",
        "fl_g": "I048/090 G",
        "address": "I048/220 aircraft address",
        "track_number": "I048/161 TRN",
    },
    34: {
        "sac": "I034/010 SAC",
        "sic": "I034/010 SIC",
        "msg_type": "I034/000 message type",
        "tod": "I034/030 time of day [s]",
        "sector_deg": "I034/020 sector azimuth [deg]",
        "rotation_s": "I034/041 antenna rotation period [s]",
        "cfg_psr": "I034/050 PSR subfield present (0/1; -1 without I034/050)",
        "cfg_ssr": "I034/050 SSR subfield present",
        "cfg_mds": "I034/050 MDS subfield present",
        "cfg_nogo": "I034/050 COM NOGO",
        "height_m": "I034/120 height [m]",
        "lat_deg": "I034/120 latitude [deg]",
        "lon_deg": "I034/120 longitude [deg]",
        "coll_range_nm": "I034/090 range error [NM]",
        "coll_azimuth_deg": "I034/090 azimuth error [deg]",
    },
    21: {
        "sac": "I021/010 SAC",
        "sic": "I021/010 SIC",
        "atp": "I021/040 ATP",
        "sim": "I021/040 SIM",
        "tst": "I021/040 TST",
        "track_number": "I021/161 track number (2.x)",
        "t_position": "I021/071 time of applicability for position [s] (2.x)",
        "t_reception": "I021/073 time of message reception for position [s] (2.x)",
        "t_transmission": "I021/077 time of report transmission [s] (2.x)",
        "tod": "I021/030 time of day [s] (0.2x)",
        "address": "I021/080 target address",
        "lat_deg": "I021/130 latitude [deg]",
        "lon_deg": "I021/130 longitude [deg]",
        "lat_hr_deg": "I021/131 latitude [deg] (2.x)",
        "lon_hr_deg": "I021/131 longitude [deg] (2.x)",
        "fl": "I021/145 flight level [FL]",
        "nic": "I021/090 NUCp/NIC (2.x)",
        "nacp": "I021/090 NACp (2.x, second extent)",
        "pa": "I021/090 PA (0.2x figure of merit)",
        "gh_ft": "I021/140 geometric height above the WGS-84 ellipsoid [ft]",
    },
    20: {
        "sac": "I020/010 SAC",
        "sic": "I020/010 SIC",
        "ssr": "I020/020 SSR",
        "ms": "I020/020 MS",
        "sim": "I020/020 SIM (first extent)",
        "tst": "I020/020 TST (first extent)",
        "tod": "I020/140 time of day [s]",
        "lat_deg": "I020/041 latitude [deg]",
        "lon_deg": "I020/041 longitude [deg]",
        "x_m": "I020/042 x [m]",
        "y_m": "I020/042 y [m]",
        "m3a": "I020/070 Mode 3/A code",
        "m3a_v": "I020/070 V",
        "m3a_g": "I020/070 G",
        "m3a_l": "I020/070 L",
        "fl": "I020/090 flight level [FL]",
        "fl_v": "I020/090 V",
        "fl_g": "I020/090 G",
        "address": "I020/220 target address",
        "track_number": "I020/161 track number",
        "gh_ft": "I020/105 geometric height above the WGS-84 ellipsoid [ft]",
    },
}


def _uint(buf: np.ndarray, off: np.ndarray, nbytes: int, start: int = 0) -> np.ndarray:
    """Big-endian unsigned integers of ``nbytes`` octets at ``off + start`` (all ``off`` valid)."""
    out = np.zeros(off.shape[0], dtype=np.int64)
    for k in range(nbytes):
        out = (out << 8) | buf[off + start + k].astype(np.int64)
    return out


def _signed(raw: np.ndarray, bits: int) -> np.ndarray:
    half = np.int64(1) << (bits - 1)
    return np.where(raw >= half, raw - (half << 1), raw)


class _Item:
    """Helper over one item column: presence mask and gathers of present rows."""

    def __init__(self, buf: np.ndarray, off: np.ndarray, ln: np.ndarray) -> None:
        self.buf = buf
        self.present = off >= 0
        self.idx = np.flatnonzero(self.present)
        self.off = off[self.idx]
        self.ln = ln[self.idx]
        self.n = off.shape[0]

    def uint(self, nbytes: int, start: int = 0) -> np.ndarray:
        return _uint(self.buf, self.off, nbytes, start)

    def ints(self, values: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        out = np.full(self.n, -1, dtype=np.int64)
        if mask is None:
            out[self.idx] = values
        else:
            out[self.idx[mask]] = values[mask]
        return out

    def floats(self, values: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        out = np.full(self.n, np.nan)
        if mask is None:
            out[self.idx] = values
        else:
            out[self.idx[mask]] = values[mask]
        return out


def _cols(buf, off, ln, columns):
    return {name: _Item(buf, off[:, k], ln[:, k]) for k, name in enumerate(columns)}


def _sac_sic(out: dict, it: _Item) -> None:
    out["sac"] = it.ints(it.uint(1, 0))
    out["sic"] = it.ints(it.uint(1, 1))


def _height_ft(it: _Item) -> np.ndarray:
    """I021/140, I020/105: 16-bit two's complement, LSB 6.25 ft."""
    return it.floats(_signed(it.uint(2), 16) * 6.25)


def _tod(it: _Item) -> np.ndarray:
    return it.floats(it.uint(3) * (1.0 / 128.0))


def _mode3a(out: dict, it: _Item, prefix: str = "m3a", with_l: bool = True) -> None:
    raw = it.uint(2)
    out[prefix] = it.ints(raw & 0x0FFF)
    out[prefix + "_v"] = it.ints((raw >> 15) & 1)
    out[prefix + "_g"] = it.ints((raw >> 14) & 1)
    if with_l:
        out[prefix + "_l"] = it.ints((raw >> 13) & 1)


def _fl14(out: dict, it: _Item) -> None:
    raw = it.uint(2)
    out["fl"] = it.floats(_signed(raw & 0x3FFF, 14) * 0.25)
    out["fl_v"] = it.ints((raw >> 15) & 1)
    out["fl_g"] = it.ints((raw >> 14) & 1)


def cat048(buf: np.ndarray, off: np.ndarray, ln: np.ndarray, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    c = _cols(buf, off, ln, columns)
    out: dict[str, np.ndarray] = {}
    _sac_sic(out, c["010"])
    out["tod"] = _tod(c["140"])
    it = c["020"]
    b0 = it.uint(1)
    out["typ"] = it.ints(b0 >> 5)
    out["sim"] = it.ints((b0 >> 4) & 1)
    out["rdp"] = it.ints((b0 >> 3) & 1)
    out["spi"] = it.ints((b0 >> 2) & 1)
    out["rab"] = it.ints((b0 >> 1) & 1)
    has_ext = (b0 & 1) == 1
    b1 = np.zeros_like(b0)
    if has_ext.any():
        b1[has_ext] = _uint(buf, it.off[has_ext], 1, 1)
    out["tst"] = it.ints(b1 >> 7, has_ext)
    it = c["040"]
    out["rho_nm"] = it.floats(it.uint(2, 0) * (1.0 / 256.0))
    out["theta_deg"] = it.floats(it.uint(2, 2) * (360.0 / 65536.0))
    _mode3a(out, c["070"])
    _fl14(out, c["090"])
    out["address"] = c["220"].ints(c["220"].uint(3))
    out["track_number"] = c["161"].ints(c["161"].uint(2) & 0x0FFF)
    return out


def cat034(buf: np.ndarray, off: np.ndarray, ln: np.ndarray, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    c = _cols(buf, off, ln, columns)
    out: dict[str, np.ndarray] = {}
    _sac_sic(out, c["010"])
    out["msg_type"] = c["000"].ints(c["000"].uint(1))
    out["tod"] = _tod(c["030"])
    out["sector_deg"] = c["020"].floats(c["020"].uint(1) * (360.0 / 256.0))
    out["rotation_s"] = c["041"].floats(c["041"].uint(2) * (1.0 / 128.0))
    # I034/050: compound, primary subfield bits COM, -, -, PSR, SSR, MDS (then FX); COM is 1 octet
    it = c["050"]
    prim = it.uint(1)
    out["cfg_psr"] = it.ints((prim >> 4) & 1)
    out["cfg_ssr"] = it.ints((prim >> 3) & 1)
    out["cfg_mds"] = it.ints((prim >> 2) & 1)
    has_com = ((prim >> 7) & 1) == 1
    com = np.zeros_like(prim)
    if has_com.any():
        com[has_com] = _uint(buf, it.off[has_com], 1, 1)
    out["cfg_nogo"] = it.ints(com >> 7, has_com)
    it = c["120"]
    out["height_m"] = it.floats(_signed(it.uint(2, 0), 16).astype(np.float64))
    out["lat_deg"] = it.floats(_signed(it.uint(3, 2), 24) * (180.0 / 2**23))
    out["lon_deg"] = it.floats(_signed(it.uint(3, 5), 24) * (180.0 / 2**23))
    it = c["090"]
    out["coll_range_nm"] = it.floats(_signed(it.uint(1, 0), 8) * (1.0 / 128.0))
    out["coll_azimuth_deg"] = it.floats(_signed(it.uint(1, 1), 8) * (360.0 / 2**14))
    return out


def cat021_v2(buf: np.ndarray, off: np.ndarray, ln: np.ndarray, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    c = _cols(buf, off, ln, columns)
    out: dict[str, np.ndarray] = {}
    _sac_sic(out, c["010"])
    it = c["040"]
    b0 = it.uint(1)
    out["atp"] = it.ints(b0 >> 5)
    has_ext = (b0 & 1) == 1
    b1 = np.zeros_like(b0)
    if has_ext.any():
        b1[has_ext] = _uint(buf, it.off[has_ext], 1, 1)
    out["sim"] = it.ints((b1 >> 5) & 1, has_ext)
    out["tst"] = it.ints((b1 >> 4) & 1, has_ext)
    out["track_number"] = c["161"].ints(c["161"].uint(2) & 0x0FFF)
    out["t_position"] = _tod(c["071"])
    out["t_reception"] = _tod(c["073"])
    out["t_transmission"] = _tod(c["077"])
    out["tod"] = np.full(it.n, np.nan)
    out["address"] = c["080"].ints(c["080"].uint(3))
    it = c["130"]
    out["lat_deg"] = it.floats(_signed(it.uint(3, 0), 24) * (180.0 / 2**23))
    out["lon_deg"] = it.floats(_signed(it.uint(3, 3), 24) * (180.0 / 2**23))
    it = c["131"]
    out["lat_hr_deg"] = it.floats(_signed(it.uint(4, 0), 32) * (180.0 / 2**30))
    out["lon_hr_deg"] = it.floats(_signed(it.uint(4, 4), 32) * (180.0 / 2**30))
    out["fl"] = c["145"].floats(_signed(c["145"].uint(2), 16) * 0.25)
    it = c["090"]
    q0 = it.uint(1)
    out["nic"] = it.ints((q0 >> 1) & 0x0F)
    has_ext = (q0 & 1) == 1
    q1 = np.zeros_like(q0)
    if has_ext.any():
        q1[has_ext] = _uint(buf, it.off[has_ext], 1, 1)
    out["nacp"] = it.ints((q1 >> 1) & 0x0F, has_ext)
    out["pa"] = np.full(it.n, -1, dtype=np.int64)
    out["gh_ft"] = _height_ft(c["140"])
    return out


def _cat021_v0(buf, off, ln, columns, pos_bytes: int, pos_lsb: float) -> dict[str, np.ndarray]:
    c = _cols(buf, off, ln, columns)
    out: dict[str, np.ndarray] = {}
    _sac_sic(out, c["010"])
    it = c["040"]
    b0 = it.uint(1, 0)
    b1 = it.uint(1, 1)
    out["atp"] = it.ints(b1 >> 5)
    out["sim"] = it.ints((b0 >> 5) & 1)
    out["tst"] = it.ints((b0 >> 4) & 1)
    n = it.n
    out["track_number"] = np.full(n, -1, dtype=np.int64)
    for k in ("t_position", "t_reception", "t_transmission", "lat_hr_deg", "lon_hr_deg"):
        out[k] = np.full(n, np.nan)
    out["tod"] = _tod(c["030"])
    out["address"] = c["080"].ints(c["080"].uint(3))
    it = c["130"]
    half = pos_bytes // 2
    out["lat_deg"] = it.floats(_signed(it.uint(half, 0), 8 * half) * pos_lsb)
    out["lon_deg"] = it.floats(_signed(it.uint(half, half), 8 * half) * pos_lsb)
    out["fl"] = c["145"].floats(_signed(c["145"].uint(2), 16) * 0.25)
    out["nic"] = np.full(n, -1, dtype=np.int64)
    out["nacp"] = np.full(n, -1, dtype=np.int64)
    it = c["090"]
    # I021/090 figure of merit: AC(2) MN(2) DC(2) spare(6) PA(4); libasterix reads PA as signed 4 bit
    out["pa"] = it.ints(_signed(it.uint(2) & 0x0F, 4))
    out["gh_ft"] = _height_ft(c["140"])
    return out


def cat021_v026(buf, off, ln, columns):
    return _cat021_v0(buf, off, ln, columns, 8, 180.0 / 2**25)


def cat021_v023(buf, off, ln, columns):
    return _cat021_v0(buf, off, ln, columns, 6, 180.0 / 2**23)


def cat020(buf: np.ndarray, off: np.ndarray, ln: np.ndarray, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    c = _cols(buf, off, ln, columns)
    out: dict[str, np.ndarray] = {}
    _sac_sic(out, c["010"])
    it = c["020"]
    b0 = it.uint(1)
    out["ssr"] = it.ints(b0 >> 7)
    out["ms"] = it.ints((b0 >> 6) & 1)
    has_ext = (b0 & 1) == 1
    b1 = np.zeros_like(b0)
    if has_ext.any():
        b1[has_ext] = _uint(buf, it.off[has_ext], 1, 1)
    out["sim"] = it.ints((b1 >> 2) & 1, has_ext)
    out["tst"] = it.ints((b1 >> 1) & 1, has_ext)
    out["tod"] = _tod(c["140"])
    it = c["041"]
    out["lat_deg"] = it.floats(_signed(it.uint(4, 0), 32) * (180.0 / 2**25))
    out["lon_deg"] = it.floats(_signed(it.uint(4, 4), 32) * (180.0 / 2**25))
    it = c["042"]
    out["x_m"] = it.floats(_signed(it.uint(3, 0), 24) * 0.5)
    out["y_m"] = it.floats(_signed(it.uint(3, 3), 24) * 0.5)
    _mode3a(out, c["070"], with_l=True)
    _fl14(out, c["090"])
    out["address"] = c["220"].ints(c["220"].uint(3))
    out["track_number"] = c["161"].ints(c["161"].uint(2) & 0x0FFF)
    out["gh_ft"] = _height_ft(c["105"])
    return out


EXTRACTORS: dict[tuple[int, str], Callable[..., dict[str, np.ndarray]]] = {
    (48, "1.32"): cat048,
    (34, "1.29"): cat034,
    (21, "2.7"): cat021_v2,
    (21, "0.26"): cat021_v026,
    (21, "0.23"): cat021_v023,
    (20, "1.10"): cat020,
}
