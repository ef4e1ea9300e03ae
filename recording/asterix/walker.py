"""numba kernels of the fast ASTERIX decoder: data block splitting and record walking.

Both kernels work on one contiguous ``uint8`` buffer (a raw file, or the UDP payloads of a capture laid
end to end) and return integer arrays only; interpreting the bits of the extracted items is done
vectorised in numpy by :mod:`recording.asterix.extract`.

Data block (ASTERIX part 1): ``CAT`` (1 octet), ``LEN`` (2 octets, big endian, whole block including
these 3 octets), then records. A record is an FSPEC (octets whose last bit FX says another follows; the
other 7 bits flag the presence of the items of field reference numbers 1, 2, ...) followed by the flagged
items in FRN order. The acceptance rules are those of the reference codec (libasterix strict parsing):
a block is decoded only if its records exactly fill it and every record parses; see :data:`ERRORS`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from recording.asterix.specs import (
    KIND_COMPOUND,
    KIND_EXPLICIT,
    KIND_EXTENDED,
    KIND_FIXED,
    KIND_REP,
    KIND_REPFX,
    Layout,
)

# record-level errors (walk_records)
ERR_ITEM_TRUNCATED = 1
ERR_FSPEC_TRUNCATED = 2
ERR_FSPEC_TOO_LONG = 3
ERR_UNDEFINED_FRN = 4
ERR_EXTENSION = 5
ERR_EXPLICIT_ZERO = 6
ERR_COMPOUND_FSPEC = 7
ERR_COMPOUND_UNDEFINED = 8
# block-level errors (split_blocks)
ERR_HEADER_TRUNCATED = 20
ERR_BAD_LEN = 21
ERR_BLOCK_TRUNCATED = 22

ERRORS: dict[int, str] = {
    ERR_ITEM_TRUNCATED: "item runs past the end of the data block (wrong LEN or truncated record)",
    ERR_FSPEC_TRUNCATED: "FSPEC runs past the end of the data block",
    ERR_FSPEC_TOO_LONG: "FSPEC longer than the edition's UAP",
    ERR_UNDEFINED_FRN: "FSPEC flags an item the edition does not define",
    ERR_EXTENSION: "extended item has more extents than the edition defines",
    ERR_EXPLICIT_ZERO: "explicit-length item with length 0",
    ERR_COMPOUND_FSPEC: "compound item's primary subfield too long or truncated",
    ERR_COMPOUND_UNDEFINED: "compound item flags a subfield the edition does not define",
    ERR_HEADER_TRUNCATED: "truncated data block header (fewer than 3 octets left)",
    ERR_BAD_LEN: "data block LEN smaller than 3",
    ERR_BLOCK_TRUNCATED: "data block LEN runs past the end of the data (truncated block or wrong LEN)",
}


@nb.njit(cache=True)
def _fspec_end(buf, pos, end, max_bytes):
    """End of the FSPEC at ``pos`` (negative error code on failure). Mirrors libasterix Fspec.parse."""
    n = 0
    p = pos
    last = 1
    while p < end:
        last = buf[p] & 1
        n += 1
        p += 1
        if last == 0:
            break
    if n == 0:
        return -ERR_FSPEC_TRUNCATED
    if n > max_bytes:
        return -ERR_FSPEC_TOO_LONG
    if last == 1:
        return -ERR_FSPEC_TRUNCATED
    return p


@nb.njit(cache=True)
def _simple_end(buf, pos, end, kind, a, b, ext_nbytes, ext_fx):
    """End of a non-compound item starting at ``pos`` (negative error code on failure)."""
    if kind == KIND_FIXED:
        p = pos + a
        if p > end:
            return -ERR_ITEM_TRUNCATED
        return p
    if kind == KIND_EXTENDED:
        p = pos
        for g in range(b):
            p += ext_nbytes[a + g]
            if p > end:
                return -ERR_ITEM_TRUNCATED
            if ext_fx[a + g] == 0:
                return p
            if (buf[p - 1] & 1) == 0:
                return p
            if g == b - 1:
                return -ERR_EXTENSION
        return p
    if kind == KIND_REP:
        if pos + a > end:
            return -ERR_ITEM_TRUNCATED
        cnt = 0
        for i in range(a):
            cnt = (cnt << 8) | buf[pos + i]
        p = pos + a + cnt * b
        if p > end:
            return -ERR_ITEM_TRUNCATED
        return p
    if kind == KIND_REPFX:
        p = pos
        while True:
            p += a
            if p > end:
                return -ERR_ITEM_TRUNCATED
            if (buf[p - 1] & 1) == 0:
                return p
    if kind == KIND_EXPLICIT:
        if pos + 1 > end:
            return -ERR_ITEM_TRUNCATED
        n = buf[pos]
        if n == 0:
            return -ERR_EXPLICIT_ZERO
        p = pos + n
        if p > end:
            return -ERR_ITEM_TRUNCATED
        return p
    return -ERR_UNDEFINED_FRN


@nb.njit(cache=True)
def _item_end(buf, pos, end, node, nodes, ext_nbytes, ext_fx, comp_children):
    kind = nodes[node, 0]
    a = nodes[node, 1]
    b = nodes[node, 2]
    if kind != KIND_COMPOUND:
        return _simple_end(buf, pos, end, kind, a, b, ext_nbytes, ext_fx)
    c = nodes[node, 3]
    p = _fspec_end(buf, pos, end, a)
    if p < 0:
        return -ERR_COMPOUND_FSPEC
    q = p
    slot = 0
    for i in range(pos, p):
        byte = buf[i]
        for bit in range(7):
            if (byte >> (7 - bit)) & 1:
                if slot >= c:
                    return -ERR_COMPOUND_UNDEFINED
                child = comp_children[b + slot]
                if child < 0:
                    return -ERR_COMPOUND_UNDEFINED
                q = _simple_end(buf, q, end, nodes[child, 0], nodes[child, 1], nodes[child, 2], ext_nbytes, ext_fx)
                if q < 0:
                    return q
            slot += 1
    return q


@nb.njit(cache=True)
def split_blocks(buf, seg_start, seg_end, resync, known_cats):
    """Split segments of ``buf`` into data blocks.

    Segments are the UDP payloads of a capture or the whole of a raw file. Returns ``(blk_start,
    blk_end, blk_seg, bad_pos, bad_code, bad_skip)``: the byte range and segment of each data block whose
    LEN fits, and the position, error code and skipped byte count of each problem. After a problem the
    rest of a datagram is skipped; in a segment with ``resync`` set (raw file) the next position where a
    block of a ``known_cats`` category with a fitting LEN starts (and is followed by another fitting
    header or the end) is searched and decoding goes on from there.
    """
    nseg = seg_start.shape[0]
    cap = 1024
    bs = np.empty(cap, np.int64)
    be = np.empty(cap, np.int64)
    bg = np.empty(cap, np.int32)
    nb_ = 0
    pcap = 16
    pp = np.empty(pcap, np.int64)
    pc = np.empty(pcap, np.int32)
    pk = np.empty(pcap, np.int64)
    npb = 0
    for s in range(nseg):
        pos = seg_start[s]
        end = seg_end[s]
        while pos < end:
            code = 0
            if end - pos < 3:
                code = ERR_HEADER_TRUNCATED
            else:
                n = (np.int64(buf[pos + 1]) << 8) | np.int64(buf[pos + 2])
                if n < 3:
                    code = ERR_BAD_LEN
                elif pos + n > end:
                    code = ERR_BLOCK_TRUNCATED
            if code == 0:
                if nb_ == cap:
                    cap *= 2
                    bs2 = np.empty(cap, np.int64)
                    be2 = np.empty(cap, np.int64)
                    bg2 = np.empty(cap, np.int32)
                    bs2[:nb_] = bs[:nb_]
                    be2[:nb_] = be[:nb_]
                    bg2[:nb_] = bg[:nb_]
                    bs, be, bg = bs2, be2, bg2
                bs[nb_] = pos
                be[nb_] = pos + n
                bg[nb_] = s
                nb_ += 1
                pos += n
                continue
            nxt = end
            if resync[s]:
                q = pos + 1
                while q + 3 <= end:
                    cat = buf[q]
                    ok = False
                    for k in range(known_cats.shape[0]):
                        if known_cats[k] == cat:
                            ok = True
                    if ok:
                        m = (np.int64(buf[q + 1]) << 8) | np.int64(buf[q + 2])
                        if m >= 4 and q + m <= end:
                            r = q + m
                            if r == end:
                                break
                            if r + 3 <= end:
                                m2 = (np.int64(buf[r + 1]) << 8) | np.int64(buf[r + 2])
                                if m2 >= 3 and r + m2 <= end:
                                    break
                    q += 1
                nxt = q if q + 3 <= end else end
            if npb == pcap:
                pcap *= 2
                pp2 = np.empty(pcap, np.int64)
                pc2 = np.empty(pcap, np.int32)
                pk2 = np.empty(pcap, np.int64)
                pp2[:npb] = pp[:npb]
                pc2[:npb] = pc[:npb]
                pk2[:npb] = pk[:npb]
                pp, pc, pk = pp2, pc2, pk2
            pp[npb] = pos
            pc[npb] = code
            pk[npb] = nxt - pos
            npb += 1
            pos = nxt
    return bs[:nb_], be[:nb_], bg[:nb_], pp[:npb], pc[:npb], pk[:npb]


RESYNC_LOOKAHEAD = 3 + 65535 + 3 + 65535
"""Octets after a candidate position that the resync rule of :func:`split_blocks` may read."""


@nb.njit(cache=True)
def split_raw_window(buf, base, final, pend_pos, pend_code, pend_cat, known_cats):
    """:func:`split_blocks` of a raw file read in windows (a gzip stream): the same blocks and problems.

    ``buf`` holds the file from offset ``base`` on (the unconsumed rest of the previous window, then new data;
    ``final`` if it reaches the end of the file). A problem whose resync search was still running at the end of
    the previous window is passed in as ``pend_pos`` (its file offset), ``pend_code`` (0: none) and
    ``pend_cat`` (the octet at its start); the search goes on at ``buf[0]``. In a window that is not
    ``final`` only what the data in hand decides is taken: a block header or block that runs past the end,
    and resync candidates closer than :data:`RESYNC_LOOKAHEAD` to the end, wait for the next window.

    Returns ``(blk_start, blk_end, bad_pos, bad_code, bad_skip, bad_cat, stop, pend_pos, pend_code,
    pend_cat)``: block ranges in ``buf``; problems by file offset, code, skipped octets and first octet;
    the position of ``buf`` the next window starts at and the pending problem.
    """
    end = buf.shape[0]
    is_known = np.zeros(256, np.bool_)
    for k in range(known_cats.shape[0]):
        is_known[known_cats[k]] = True
    cap = 1024
    bs = np.empty(cap, np.int64)
    be = np.empty(cap, np.int64)
    nb_ = 0
    pcap = 16
    pp = np.empty(pcap, np.int64)
    pc = np.empty(pcap, np.int32)
    pk = np.empty(pcap, np.int64)
    pt = np.empty(pcap, np.int64)
    npb = 0
    pos = 0
    while True:
        if pend_code == 0:
            if pos >= end:
                break
            code = 0
            n = 0
            if end - pos < 3:
                if not final:
                    break
                code = ERR_HEADER_TRUNCATED
            else:
                n = (np.int64(buf[pos + 1]) << 8) | np.int64(buf[pos + 2])
                if n < 3:
                    code = ERR_BAD_LEN
                elif pos + n > end:
                    if not final:
                        break
                    code = ERR_BLOCK_TRUNCATED
            if code == 0:
                if nb_ == cap:
                    cap *= 2
                    bs2 = np.empty(cap, np.int64)
                    be2 = np.empty(cap, np.int64)
                    bs2[:nb_] = bs[:nb_]
                    be2[:nb_] = be[:nb_]
                    bs, be = bs2, be2
                bs[nb_] = pos
                be[nb_] = pos + n
                nb_ += 1
                pos += n
                continue
            pend_pos = base + pos
            pend_code = code
            pend_cat = np.int64(buf[pos])
            q = pos + 1
        else:
            q = pos
        found = False
        waiting = False
        q_stop = end - 2  # candidates q with q + 3 <= end
        if not final and end - RESYNC_LOOKAHEAD + 1 < q_stop:
            q_stop = end - RESYNC_LOOKAHEAD + 1  # the rest waits for the next window
            waiting = True
        while q < q_stop:
            if is_known[buf[q]]:
                m = (np.int64(buf[q + 1]) << 8) | np.int64(buf[q + 2])
                if m >= 4 and q + m <= end:
                    r = q + m
                    if r == end:
                        found = True
                        break
                    if r + 3 <= end:
                        m2 = (np.int64(buf[r + 1]) << 8) | np.int64(buf[r + 2])
                        if m2 >= 3 and r + m2 <= end:
                            found = True
                            break
            q += 1
        if not found and (waiting or not final):
            pos = q
            break
        nxt = q if found else end
        if npb == pcap:
            pcap *= 2
            pp2 = np.empty(pcap, np.int64)
            pc2 = np.empty(pcap, np.int32)
            pk2 = np.empty(pcap, np.int64)
            pt2 = np.empty(pcap, np.int64)
            pp2[:npb] = pp[:npb]
            pc2[:npb] = pc[:npb]
            pk2[:npb] = pk[:npb]
            pt2[:npb] = pt[:npb]
            pp, pc, pk, pt = pp2, pc2, pk2, pt2
        pp[npb] = pend_pos
        pc[npb] = pend_code
        pk[npb] = base + nxt - pend_pos
        pt[npb] = pend_cat
        npb += 1
        pend_code = 0
        pos = nxt
    return (bs[:nb_], be[:nb_], pp[:npb], pc[:npb], pk[:npb], pt[:npb], pos, pend_pos, pend_code, pend_cat)


@nb.njit(cache=True)
def walk_records(buf, blk_start, blk_end, uap, fspec_max, want, ncols, nodes, ext_nbytes, ext_fx, comp_children):
    """Walk the records of data blocks of one category edition.

    Returns ``(rec_pos, rec_blk, item_off, item_len, blk_status, blk_err_pos, blk_nrec)``: per decoded
    record its start offset, block index, and for each extracted column (``want[frn - 1]``) the offset
    and length of the item (``-1``/0 where absent); per block the error code (0 = decoded), the offset of
    the failing record or item, and the number of records. A block with an error contributes no records
    (libasterix rejects the whole block too).
    """
    nblk = blk_start.shape[0]
    total = 0
    for k in range(nblk):
        total += blk_end[k] - blk_start[k]
    cap = max(64, total // 12)
    rec_pos = np.empty(cap, np.int64)
    rec_blk = np.empty(cap, np.int32)
    item_off = np.empty((cap, ncols), np.int64)
    item_len = np.empty((cap, ncols), np.int32)
    blk_status = np.zeros(nblk, np.int32)
    blk_err_pos = np.full(nblk, -1, np.int64)
    blk_nrec = np.zeros(nblk, np.int32)
    n_frn = uap.shape[0]
    nrec = 0
    for k in range(nblk):
        end = blk_end[k]
        pos = blk_start[k] + 3
        first = nrec
        status = 0
        err_pos = -1
        while pos < end:
            if nrec == cap:
                cap *= 2
                rp2 = np.empty(cap, np.int64)
                rb2 = np.empty(cap, np.int32)
                io2 = np.empty((cap, ncols), np.int64)
                il2 = np.empty((cap, ncols), np.int32)
                rp2[:nrec] = rec_pos[:nrec]
                rb2[:nrec] = rec_blk[:nrec]
                io2[:nrec] = item_off[:nrec]
                il2[:nrec] = item_len[:nrec]
                rec_pos, rec_blk, item_off, item_len = rp2, rb2, io2, il2
            for c in range(ncols):
                item_off[nrec, c] = -1
                item_len[nrec, c] = 0
            p = _fspec_end(buf, pos, end, fspec_max)
            if p < 0:
                status = -p
                err_pos = pos
                break
            q = p
            frn = 0
            for i in range(pos, p):
                byte = buf[i]
                for bit in range(7):
                    if (byte >> (7 - bit)) & 1:
                        if frn >= n_frn or uap[frn] < 0:
                            status = ERR_UNDEFINED_FRN
                            err_pos = q
                            break
                        node = uap[frn]
                        if nodes[node, 0] == KIND_FIXED:  # most items: no call
                            r = q + nodes[node, 1]
                            if r > end:
                                r = -ERR_ITEM_TRUNCATED
                        else:
                            r = _item_end(buf, q, end, node, nodes, ext_nbytes, ext_fx, comp_children)
                        if r < 0:
                            status = -r
                            err_pos = q
                            break
                        col = want[frn]
                        if col >= 0:
                            item_off[nrec, col] = q
                            item_len[nrec, col] = r - q
                        q = r
                    frn += 1
                if status != 0:
                    break
            if status != 0:
                break
            rec_pos[nrec] = pos
            rec_blk[nrec] = k
            nrec += 1
            pos = q
        if status != 0:
            nrec = first
            blk_status[k] = status
            blk_err_pos[k] = err_pos
        else:
            blk_nrec[k] = nrec - first
    return (rec_pos[:nrec], rec_blk[:nrec], item_off[:nrec], item_len[:nrec], blk_status, blk_err_pos, blk_nrec)


def walk(buf: np.ndarray, blk_start: np.ndarray, blk_end: np.ndarray, lay: Layout):
    """:func:`walk_records` for the category edition ``lay``."""
    return walk_records(
        buf,
        blk_start.astype(np.int64),
        blk_end.astype(np.int64),
        lay.uap,
        lay.fspec_max,
        lay.want,
        len(lay.columns),
        lay.nodes,
        lay.ext_nbytes,
        lay.ext_fx,
        lay.comp_children,
    )
