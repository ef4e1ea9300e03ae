"""The streaming multipart receiver: files go to disk piece by piece (memory stays bounded whatever the upload
size), the size limit cuts a body off while it streams, names are made safe."""

from __future__ import annotations

import asyncio
import hashlib
import tracemalloc

import pytest
from starlette.requests import Request

from api.errors import ApiError
from api.uploads import receive_upload, safe_name
from atcbias.enums import ErrorCode

BOUNDARY = "----atcbias-test-boundary"
PIECE = 64 * 1024


def body_pieces(files: list[tuple[str, str, int]]):
    """The multipart body of ``[(field, filename, size)]`` with deterministic content, in PIECE-sized pieces,
    generated on the fly (never whole in memory). Yields ``(bytes, {filename: sha256})`` once at the end."""
    digests = {}
    for field, name, size in files:
        yield (
            f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="{field}"; filename="{name}"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n"
        ).encode()
        h = hashlib.sha256()
        block = hashlib.sha256(name.encode()).digest() * (PIECE // 32)
        sent = 0
        while sent < size:
            piece = block[: min(PIECE, size - sent)]
            h.update(piece)
            sent += len(piece)
            yield piece
        digests[name] = h.hexdigest()
        yield b"\r\n"
    yield f"--{BOUNDARY}--\r\n".encode()
    body_pieces.digests = digests


def make_request(pieces, content_length: int | None = None) -> Request:
    it = iter(pieces)

    async def receive():
        try:
            return {"type": "http.request", "body": next(it), "more_body": True}
        except StopIteration:
            return {"type": "http.request", "body": b"", "more_body": False}

    headers = [(b"content-type", f"multipart/form-data; boundary={BOUNDARY}".encode())]
    if content_length is not None:
        headers.append((b"content-length", str(content_length).encode()))
    return Request({"type": "http", "method": "POST", "path": "/recordings", "headers": headers}, receive)


def test_large_upload_streams_to_disk_with_bounded_memory(tmp_path):
    size = 48 * 1024 * 1024
    files = [("sensors", "sensors.json", 2000), ("files", "radar.csv", size), ("files", "adsb.csv.gz", size // 3)]
    tracemalloc.start()
    try:
        staged = asyncio.run(
            receive_upload(
                make_request(body_pieces(files)), staging=tmp_path, max_bytes=1 << 31, chunk_bytes=1024 * 1024
            )
        )
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 8 * 1024 * 1024, f"peak {peak / 1e6:.1f} MB while receiving {size * 4 / 3 / 1e6:.0f} MB"
    assert staged.sensors.name == "sensors.json" and [f.name for f in staged.files] == ["radar.csv", "adsb.csv.gz"]
    for f in (staged.sensors, *staged.files):
        assert hashlib.sha256(f.path.read_bytes()).hexdigest() == body_pieces.digests[f.name]
        assert f.bytes == f.path.stat().st_size
    assert staged.total_bytes == 2000 + size + size // 3


def test_limit_cuts_off_a_streaming_body(tmp_path):
    files = [("sensors", "sensors.json", 100), ("files", "radar.csv", 10 * 1024 * 1024)]
    seen = []

    def counting():
        for p in body_pieces(files):
            seen.append(len(p))
            yield p

    with pytest.raises(ApiError) as exc:
        asyncio.run(
            receive_upload(make_request(counting()), staging=tmp_path, max_bytes=1024 * 1024, chunk_bytes=256 * 1024)
        )
    assert exc.value.code is ErrorCode.upload_too_large
    assert sum(seen) < 2 * 1024 * 1024  # stopped reading soon after the limit, not at the end of the body


def test_declared_length_beyond_the_limit_is_refused_before_reading(tmp_path):
    def never():
        raise AssertionError("the body must not be read")
        yield b""

    with pytest.raises(ApiError) as exc:
        asyncio.run(
            receive_upload(
                make_request(never(), content_length=10_000), staging=tmp_path, max_bytes=9_999, chunk_bytes=1024
            )
        )
    assert exc.value.code is ErrorCode.upload_too_large


def test_truncated_body_is_refused(tmp_path):
    pieces = list(body_pieces([("sensors", "sensors.json", 100), ("files", "radar.csv", 5000)]))[:-3]
    with pytest.raises(ApiError) as exc:
        asyncio.run(receive_upload(make_request(pieces), staging=tmp_path, max_bytes=1 << 20, chunk_bytes=1024))
    assert exc.value.code is ErrorCode.invalid_upload


@pytest.mark.parametrize(
    "name,safe",
    [
        ("radar.csv", "radar.csv"),
        ("C:\\data\\radar 1.csv", "radar_1.csv"),
        ("../../etc/passwd", "passwd"),
        ("..hidden.csv", "hidden.csv"),
        ("réseau.parquet", "r_seau.parquet"),
    ],
)
def test_safe_names(name, safe):
    assert safe_name(name) == safe


@pytest.mark.parametrize("name", ["", "..", "/", "dir/"])
def test_unusable_names(name):
    with pytest.raises(ApiError):
        safe_name(name)
