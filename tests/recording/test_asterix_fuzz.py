"""Fuzzing the ASTERIX decoder (hypothesis, fixed seed, bounded examples; < 30 s).

Properties: on any input ``decode_asterix`` returns (never raises with a valid setup, never hangs: each
example has a deadline); the summary accounts for every data block; and on mutated valid data the fast
path accepts and rejects exactly the blocks libasterix accepts and rejects, with identical values.
"""

from __future__ import annotations

import os
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from recording.asterix import decode_asterix
from recording.asterix.specs import layout
from tests.recording.test_asterix_decode import _recording
from tests.recording.test_asterix_support import (
    assert_fields_equal,
    make_pcap,
    make_pcapng,
    random_blocks,
    demo_setup,
    udp_ipv4_frame,
)

SCALE = int(os.environ.get("ASTERIX_FUZZ_SCALE", "1"))
"""Example-count multiplier; above 1 (a long local run) the examples are drawn at random, not from the fixed
seed."""
SETTINGS = dict(
    derandomize=SCALE == 1,
    database=None,
    deadline=timedelta(seconds=3),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _valid_stream() -> bytes:
    """~40 data blocks of every decoded category: encoder output plus structurally random records."""
    import tempfile
    from pathlib import Path

    from recording.asterix import write_asterix

    rec = _recording(n=60, seed=2)
    with tempfile.TemporaryDirectory() as d:
        parts = [p.read_bytes() for p in write_asterix(rec, Path(d), engine="fast", records_per_block=8)]
    rng = np.random.default_rng(9)
    for cat, ed in ((48, "1.32"), (34, "1.29"), (20, "1.10"), (21, "2.7")):
        parts.append(random_blocks(layout(cat, ed), rng, 3, max_records=3, p_item=0.4))
    return b"".join(parts)


VALID = _valid_stream()
SETUP = demo_setup()


def _blocks(data: bytes) -> list[bytes]:
    out, o = [], 0
    while o + 3 <= len(data):
        n = int.from_bytes(data[o + 1 : o + 3], "big")
        out.append(data[o : o + n])
        o += n
    return out


@pytest.fixture(scope="module", autouse=True)
def _warm():
    decode_asterix(VALID, SETUP, "warm")  # numba compilation outside the per-example deadline


def _check_accounting(res) -> None:
    s = res.summary
    assert sum(s.records.values()) == sum(len(f["sac"]) for f in res.fields.values())
    assert s.skipped_total == sum(s.skipped_by_reason.values()) >= len(s.skipped)
    decoded = sum(s.blocks_decoded.values())
    block_skips = sum(1 for e in s.skipped if e.error_offset is not None or "is not decoded" in e.reason)
    assert decoded + block_skips == s.blocks
    for t in res.tables():
        assert len(t) <= sum(s.records.values())
        assert np.all(np.isfinite(t.time))


@settings(max_examples=150 * SCALE, **SETTINGS)
@given(st.binary(max_size=3000))
def test_random_bytes(data):
    res = decode_asterix(data, SETUP, "random.bin")
    _check_accounting(res)


@settings(max_examples=60 * SCALE, **SETTINGS)
@given(
    st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(0, 255)), min_size=1, max_size=12),
    st.integers(0, len(VALID)),
    st.binary(max_size=40),
)
def test_mutated_blocks_fast_path_agrees_with_libasterix(mutations, cut, insert):
    """Byte flips, a cut and an insertion in a valid stream; the fast path and libasterix decode the
    blocks from one splitting, so they must agree on every block and every value."""
    data = bytearray(VALID)
    for pos, val in mutations:
        data[pos] = val
    data = bytes(data[:cut]) + insert + bytes(data[cut:])
    fast = decode_asterix(data, SETUP, "m.ast")
    slow = decode_asterix(data, SETUP, "m.ast", engine="libasterix")
    _check_accounting(fast)
    assert fast.summary.records == slow.summary.records
    assert fast.summary.blocks_decoded == slow.summary.blocks_decoded
    assert fast.summary.editions == slow.summary.editions
    assert [(e.offset, e.category, e.length) for e in fast.summary.skipped] == [
        (e.offset, e.category, e.length) for e in slow.summary.skipped
    ]
    for cat in fast.fields:
        assert_fields_equal(fast.fields[cat], slow.fields[cat])


@settings(max_examples=80 * SCALE, **SETTINGS)
@given(
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=10), st.booleans(), st.integers(0, 10**6)
)
def test_mutated_captures(mutations, ng, cut):
    frames = [
        (1796342400.0 + 0.01 * k, udp_ipv4_frame(b, vlan=k % 2 or None)) for k, b in enumerate(_blocks(VALID)[:15])
    ]
    cap = bytearray(make_pcapng(frames) if ng else make_pcap(frames))
    for pos, val in mutations:
        cap[pos % len(cap)] = val
    cap = cap[: max(cut % (len(cap) + 1), 0)]
    res = decode_asterix(bytes(cap), SETUP, "m.pcap")
    _check_accounting(res)
