"""A minimal PNG encoder (RGBA, 8 bits, no interlace, filter 0 on every row) for the density images.

A density of nx × ny bins becomes an nx × ny image, one pixel per bin, that the page scales up with
``image-rendering: pixelated``: a few kilobytes whatever the number of plots behind it, where the same
density drawn as SVG rectangles would need one element per bin.
"""

from __future__ import annotations

import base64
import struct
import zlib


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_rgba(pixels: list[list[tuple[int, int, int, int]]]) -> bytes:
    """PNG bytes of ``pixels``: rows top to bottom, each a list of (r, g, b, a) in 0..255."""
    height = len(pixels)
    width = len(pixels[0]) if height else 0
    if not width or any(len(row) != width for row in pixels):
        raise ValueError("pixels must be a non-empty rectangle of (r, g, b, a) tuples")
    raw = bytearray()
    for row in pixels:
        raw.append(0)
        for r, g, b, a in row:
            raw += bytes((r, g, b, a))
    header = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(bytes(raw), 9))
        + _chunk(b"IEND", b"")
    )


def data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def decode_rgba(png: bytes) -> list[list[tuple[int, int, int, int]]]:
    """Pixels of a PNG written by :func:`encode_rgba` (filter 0 only); for checking what a page shows."""
    if png[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, width, height, idat = 8, 0, 0, b""
    while pos < len(png):
        (n,) = struct.unpack(">I", png[pos : pos + 4])
        kind, data = png[pos + 4 : pos + 8], png[pos + 8 : pos + 8 + n]
        pos += 12 + n
        if kind == b"IHDR":
            width, height = struct.unpack(">II", data[:8])
            if data[8:10] != b"\x08\x06":
                raise ValueError("only 8-bit RGBA images are read")
        elif kind == b"IDAT":
            idat += data
    raw = zlib.decompress(idat)
    stride = 1 + 4 * width
    rows = []
    for y in range(height):
        line = raw[y * stride : (y + 1) * stride]
        if line[0] != 0:
            raise ValueError("only filter type 0 is read")
        rows.append([tuple(line[1 + 4 * x : 5 + 4 * x]) for x in range(width)])
    return rows
