"""Record layouts of the supported ASTERIX categories, derived from libasterix's generated specifications.

The fast decoder (:mod:`recording.asterix.walker`) does not interpret every item: it only needs to know
how long each item of the User Application Profile (UAP) is, so that it can step from item to item and
from record to record, and where the items it extracts start. That length structure is taken from the
reference codec (libasterix, ``asterix.generated``) so that both decoders agree on which records are
well formed. The layout of one category edition is flattened into small integer tables (``Layout``)
that numba can walk:

* ``uap[frn - 1]``: node index of the item with field reference number ``frn``, ``-1`` for a spare FRN.
* ``nodes[k] = (kind, a, b, c)`` with kinds

  ======== =============================================================================================
  FIXED    ``a`` octets.
  EXTENDED ``b`` groups starting at ``ext_nbytes[a]``; group ``g`` has ``ext_nbytes[a+g]`` octets and
           ends with an FX bit iff ``ext_fx[a+g]``.
  REP      repetition factor of ``a`` octets, then that many elements of ``b`` octets.
  REPFX    elements of ``a`` octets, the last bit of each being FX (continue while set).
  EXPLICIT first octet = total length including itself (0 is invalid).
  COMPOUND primary subfield (FX-extended, at most ``a`` octets) selecting ``c`` subfields whose node
           indices are ``comp_children[b : b + c]`` (``-1`` = undefined subfield).
  ======== =============================================================================================

Editions: the item structures of one category only grow from edition to edition (extended items gain
extents, spare FRNs become items), so the newest edition of a family parses the data of the older ones.
The families used are CAT048 1.32 (covers 1.21-1.32), CAT034 1.29 (1.27-1.29), CAT020 1.10 (1.9-1.10),
CAT021 2.7 (2.1-2.7), CAT021 0.26 (0.24-0.26) and CAT021 0.23 (its position item is shorter).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

KIND_FIXED = 1
KIND_EXTENDED = 2
KIND_REP = 3
KIND_REPFX = 4
KIND_EXPLICIT = 5
KIND_COMPOUND = 6

EDITIONS: dict[int, tuple[str, ...]] = {
    48: ("1.32",),
    34: ("1.29",),
    20: ("1.10",),
    21: ("2.7", "0.26", "0.23"),
}
"""Parsing editions per category; for CAT021 the candidates tried, in order of preference."""

SUPPORTED_EDITIONS: dict[int, str] = {
    48: "1.21-1.32",
    34: "1.27-1.29",
    20: "1.9-1.10",
    21: "2.1-2.7, 0.23-0.26",
}
"""Editions whose data the parsing editions above decode (documentation and summary text)."""

EXTRACTED_ITEMS: dict[tuple[int, str], tuple[str, ...]] = {
    (48, "1.32"): ("010", "140", "020", "040", "070", "090", "220", "161"),
    (34, "1.29"): ("010", "000", "030", "020", "041", "050", "120", "090"),
    (20, "1.10"): ("010", "020", "140", "041", "042", "070", "090", "220", "161", "105"),
    (21, "2.7"): ("010", "040", "161", "071", "073", "077", "080", "130", "131", "145", "090", "140"),
    (21, "0.26"): ("010", "040", "030", "130", "080", "090", "145", "140"),
    (21, "0.23"): ("010", "040", "030", "130", "080", "090", "145", "140"),
}
"""Items whose start offsets the walker records (one column each, in this order)."""


@dataclass(frozen=True)
class Layout:
    """Flattened record structure of one category edition (see module docstring)."""

    category: int
    edition: str
    fspec_max: int
    uap: np.ndarray  # int32 (n_frn,)
    names: tuple[str | None, ...]  # item name per FRN, None for spare
    nodes: np.ndarray  # int32 (n_nodes, 4)
    ext_nbytes: np.ndarray  # int32
    ext_fx: np.ndarray  # int32 (0/1)
    comp_children: np.ndarray  # int32
    want: np.ndarray  # int32 (n_frn,): column of the FRN in the walker's output, -1 if not extracted
    columns: tuple[str, ...]

    def column(self, item: str) -> int:
        return self.columns.index(item)


def spec_class(category: int, edition: str):
    """The libasterix class ``Cat_CCC_M_N`` of a category edition."""
    import asterix.generated as gen

    major, minor = (int(x) for x in edition.split("."))
    for spec in gen.manifest["CATS"][category]:
        if spec.cv_edition == (major, minor):
            return spec
    raise KeyError(f"libasterix has no CAT{category:03d} edition {edition}")


def _bits(variation) -> int:
    from asterix import base

    if issubclass(variation, (base.Element, base.Group)):
        return variation.cv_bit_size
    raise NotImplementedError(f"not a fixed-size variation: {variation}")


def _rule_variation(rule):
    from asterix import base

    if issubclass(rule, base.RuleVariationContextFree):
        return rule.cv_variation
    if issubclass(rule, base.RuleVariationDependent):
        return rule.cv_default_variation  # libasterix parses with the default structure
    raise NotImplementedError(f"unknown rule {rule}")


class _Builder:
    def __init__(self) -> None:
        self.nodes: list[tuple[int, int, int, int]] = []
        self.ext_nbytes: list[int] = []
        self.ext_fx: list[int] = []
        self.comp_children: list[int] = []

    def add(self, variation, *, inside_compound: bool = False) -> int:
        from asterix import base

        v = variation
        if issubclass(v, (base.Element, base.Group)):
            if v.cv_bit_size % 8:
                raise NotImplementedError(f"item of {v.cv_bit_size} bits is not octet aligned")
            node = (KIND_FIXED, v.cv_bit_size // 8, 0, 0)
        elif issubclass(v, base.Extended):
            start = len(self.ext_nbytes)
            for group in v.cv_items_list:
                bits = sum(1 if g is None else g[1] for g in group)
                if bits % 8:
                    raise NotImplementedError("extended group not octet aligned")
                self.ext_nbytes.append(bits // 8)
                self.ext_fx.append(1 if group[-1] is None else 0)
            node = (KIND_EXTENDED, start, len(v.cv_items_list), 0)
        elif issubclass(v, base.Repetitive):
            bits = _bits(v.cv_variation)
            if v.cv_rep_bytes is None:
                if (bits + 1) % 8:
                    raise NotImplementedError("FX-repetitive element not octet aligned")
                node = (KIND_REPFX, (bits + 1) // 8, 0, 0)
            else:
                if bits % 8:
                    raise NotImplementedError("repetitive element not octet aligned")
                node = (KIND_REP, v.cv_rep_bytes, bits // 8, 0)
        elif issubclass(v, base.Explicit):
            node = (KIND_EXPLICIT, 0, 0, 0)
        elif issubclass(v, base.Compound):
            if inside_compound:
                raise NotImplementedError("compound inside compound")
            children = [
                -1 if n is None else self.add(_rule_variation(n.cv_rule), inside_compound=True) for n in v.cv_items_list
            ]
            start = len(self.comp_children)
            self.comp_children.extend(children)
            node = (KIND_COMPOUND, v.cv_fspec_max_bytes, start, len(children))
        else:
            raise NotImplementedError(f"unsupported variation {v}")
        self.nodes.append(node)
        return len(self.nodes) - 1


@cache
def layout(category: int, edition: str) -> Layout:
    """The flattened :class:`Layout` of ``category`` in ``edition`` (built once, then cached)."""
    from asterix import base

    spec = spec_class(category, edition)
    record = spec.cv_uap.cv_record
    b = _Builder()
    uap: list[int] = []
    names: list[str | None] = []
    for item in record.cv_items_list:
        if issubclass(item, base.UapItem):
            nsp = item.cv_non_spare
            uap.append(b.add(_rule_variation(nsp.cv_rule)))
            names.append(nsp.cv_name)
        elif issubclass(item, base.UapItemSpare):
            uap.append(-1)
            names.append(None)
        else:
            raise NotImplementedError(f"CAT{category:03d}: unsupported UAP item {item}")
    if len(uap) > 7 * record.cv_fspec_max_bytes:
        raise NotImplementedError("UAP longer than its FSPEC")
    columns = EXTRACTED_ITEMS[(category, edition)]
    want = np.full(len(uap), -1, dtype=np.int32)
    for col, name in enumerate(columns):
        want[names.index(name)] = col

    def arr(x: list[int], width: int | None = None) -> np.ndarray:
        a = np.asarray(x, dtype=np.int32)
        if width is not None:
            a = a.reshape(-1, width)
        return a if a.size else np.zeros((0,) if width is None else (0, width), dtype=np.int32)

    return Layout(
        category=category,
        edition=edition,
        fspec_max=record.cv_fspec_max_bytes,
        uap=arr(uap),
        names=tuple(names),
        nodes=arr([x for n in b.nodes for x in n], 4),
        ext_nbytes=arr(b.ext_nbytes) if b.ext_nbytes else np.zeros(1, dtype=np.int32),
        ext_fx=arr(b.ext_fx) if b.ext_fx else np.zeros(1, dtype=np.int32),
        comp_children=arr(b.comp_children) if b.comp_children else np.zeros(1, dtype=np.int32),
        want=want,
        columns=columns,
    )
