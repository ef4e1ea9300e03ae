"""Artifacts between workers (estimator states, track-pass parts) in a format that cannot run code.

An artifact is a NumPy ``.npz`` archive (a zip of ``.npy`` arrays, read with ``allow_pickle=False``): every
array of the value is one member ``a<i>``, and member ``header`` holds UTF-8 JSON::

    {"format": "atcbias-artifact", "version": 1, "value": <tree>}

where ``<tree>`` describes the value generically, walking dataclass fields, so a field added to an
estimator type is carried without a change here:

==============================  ===================================================================
value                           tree
==============================  ===================================================================
None, bool, int, str            itself; float as itself, or ``{"t": "float", "v": "nan"|"inf"|"-inf"}``
numpy array (no object dtype)   ``{"t": "array", "a": i}`` (member ``a<i>``)
numpy scalar                    ``{"t": "scalar", "a": i}`` (a 0-d array)
list / tuple                    ``{"t": "list" | "tuple", "v": [...]}``
dict                            ``{"t": "dict", "k": [key trees], "v": [value trees]}``
enum member                     ``{"t": "enum", "type": "module:qualname", "v": value}``
dataclass instance              ``{"t": "dataclass", "type": "module:qualname", "f": {field: tree}}``
list / tuple of ≥ 2 instances   ``{"t": "records", "type": "module:qualname", "c": "list" | "tuple", "n": n,
of one dataclass whose fields   "f": {field: column}}``, a column being ``{"a": i, "s": j}`` (member ``a<i>``:
are arrays (one dtype and ndim  the n arrays raveled end to end; member ``a<j>``: their shapes, (n, ndim)
per field) or plain values      int64) or ``{"v": [trees]}``: two members per array field instead of one per
                                item (a track part's 265 aircraft blocks: 8 members, not 1,060; read ×12 faster)
constructible instance          ``{"t": "constructed", "type": "module:qualname", "args": [trees]}``: a class
                                that defines ``artifact_args()``, the plain-data arguments that rebuild it
                                (``estimator.geodesy.StereographicPlane``, ``RadarGeometry``)
==============================  ===================================================================

Reading resolves ``type`` only to dataclasses, enums and constructible classes of the allowed modules
(``estimator`` and below) and builds them from their fields or arguments: nothing else is imported or
called. An archive of another ``format`` or
``version``, damaged data, a type outside the allowed modules or a field the type does not have raise
:class:`ArtifactFormatError` (the worker then recomputes the artifact instead of misreading it). A reader may
leave fields of the value out (``omit``): their members are not read at all (one table of a recording).
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import io
import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FORMAT", "VERSION", "ArtifactFormatError", "dump_file", "dumps", "load_file", "loads"]

FORMAT = "atcbias-artifact"
VERSION = 2
ALLOWED_MODULES = ("estimator",)
"""Packages whose dataclasses and enums an artifact may hold."""


class ArtifactFormatError(ValueError):
    """The bytes are not an artifact this version writes (other format or version, damaged, foreign type)."""


def _type_name(tp: type) -> str:
    return f"{tp.__module__}:{tp.__qualname__}"


def _constructible(tp: type) -> bool:
    return callable(getattr(tp, "artifact_args", None))


def _allowed(module: str) -> bool:
    return any(module == m or module.startswith(m + ".") for m in ALLOWED_MODULES)


class _Writer:
    def __init__(self) -> None:
        self.arrays: dict[str, np.ndarray] = {}

    def array(self, a: np.ndarray) -> int:
        if a.dtype.hasobject:
            raise TypeError("arrays of Python objects cannot be stored as artifacts")
        i = len(self.arrays)
        self.arrays[f"a{i}"] = a
        return i

    def tree(self, value: Any) -> Any:
        if value is None or isinstance(value, (bool, str)):
            return value
        if isinstance(value, enum.Enum):
            return {"t": "enum", "type": _type_name(type(value)), "v": self.tree(value.value)}
        if isinstance(value, int):
            return value
        if isinstance(value, float):
            return value if math.isfinite(value) else {"t": "float", "v": repr(value)}
        if isinstance(value, np.ndarray):
            return {"t": "array", "a": self.array(value)}
        if isinstance(value, np.generic):
            return {"t": "scalar", "a": self.array(np.asarray(value))}
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {
                "t": "dataclass",
                "type": _type_name(type(value)),
                "f": {f.name: self.tree(getattr(value, f.name)) for f in dataclasses.fields(value)},
            }
        if _constructible(type(value)) and _allowed(type(value).__module__):
            return {
                "t": "constructed",
                "type": _type_name(type(value)),
                "args": [self.tree(a) for a in value.artifact_args()],
            }
        if isinstance(value, (list, tuple)):
            records = self.records(value)
            if records is not None:
                return records
            return {"t": "list" if isinstance(value, list) else "tuple", "v": [self.tree(v) for v in value]}
        if isinstance(value, dict):
            return {"t": "dict", "k": [self.tree(k) for k in value], "v": [self.tree(v) for v in value.values()]}
        raise TypeError(f"cannot store a {type(value).__module__}.{type(value).__qualname__} in an artifact")

    def records(self, items: list | tuple) -> dict[str, Any] | None:
        """The column tree of a list/tuple of instances of one dataclass (module docstring), or None when the
        items are not such (fewer than two, mixed types, a field of arrays of several dtypes or ranks, a field
        holding something else than arrays or plain values)."""
        if len(items) < 2:
            return None
        tp = type(items[0])
        if not dataclasses.is_dataclass(tp) or any(type(v) is not tp for v in items):
            return None
        columns: dict[str, Any] = {}
        for f in dataclasses.fields(tp):
            values = [getattr(v, f.name) for v in items]
            if all(isinstance(v, np.ndarray) for v in values):
                first = values[0]
                if first.dtype.hasobject or any(v.dtype != first.dtype or v.ndim != first.ndim for v in values):
                    return None
                shapes = np.array([v.shape for v in values], dtype=np.int64).reshape(len(values), first.ndim)
                data = np.concatenate([v.ravel() for v in values])
                columns[f.name] = {"a": self.array(data), "s": self.array(shapes)}
            elif all(v is None or isinstance(v, (bool, int, float, str)) for v in values):
                columns[f.name] = {"v": [self.tree(v) for v in values]}
            else:
                return None
        return {
            "t": "records",
            "type": _type_name(tp),
            "c": "list" if isinstance(items, list) else "tuple",
            "n": len(items),
            "f": columns,
        }


def dumps(value: Any) -> bytes:
    """The artifact bytes of ``value`` (see the module docstring for what it may contain)."""
    buf = io.BytesIO()
    _save(buf, value)
    return buf.getvalue()


def dump_file(value: Any, path: str | Path) -> Path:
    """Write the artifact of ``value`` to the file at ``path`` (member by member); returns ``path``."""
    path = Path(path)
    with open(path, "wb") as fh:
        _save(fh, value)
    return path


def _save(sink: Any, value: Any) -> None:
    writer = _Writer()
    header = {"format": FORMAT, "version": VERSION, "value": writer.tree(value)}
    members: dict[str, Any] = {
        "header": np.frombuffer(json.dumps(header, allow_nan=False).encode(), dtype=np.uint8),
        **writer.arrays,
    }
    np.savez(sink, **members)


def _resolve(name: Any) -> type:
    if not isinstance(name, str) or ":" not in name:
        raise ArtifactFormatError(f"invalid type name {name!r}")
    module, _, qualname = name.partition(":")
    if not _allowed(module):
        raise ArtifactFormatError(f"type {name} is outside the modules an artifact may hold ({ALLOWED_MODULES})")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ArtifactFormatError(f"type {name} does not exist in this version") from exc
    if not isinstance(obj, type) or not (
        dataclasses.is_dataclass(obj) or issubclass(obj, enum.Enum) or _constructible(obj)
    ):
        raise ArtifactFormatError(f"{name} is neither a dataclass, an enum nor a constructible class")
    return obj


class _Reader:
    def __init__(self, archive: Any) -> None:
        self.archive = archive

    def array(self, i: Any) -> np.ndarray:
        if not isinstance(i, int) or f"a{i}" not in self.archive.files:
            raise ArtifactFormatError(f"array member {i!r} is missing")
        return self.archive[f"a{i}"]

    def value(self, tree: Any) -> Any:
        if tree is None or isinstance(tree, (bool, int, float, str)):
            return tree
        if not isinstance(tree, dict) or "t" not in tree:
            raise ArtifactFormatError(f"invalid value tree {str(tree)[:100]}")
        kind = tree["t"]
        if kind == "float":
            if tree.get("v") not in ("nan", "inf", "-inf"):
                raise ArtifactFormatError(f"invalid float {tree.get('v')!r}")
            return float(tree["v"])
        if kind == "array":
            return self.array(tree.get("a"))
        if kind == "scalar":
            return self.array(tree.get("a"))[()]
        if kind in ("list", "tuple"):
            items = [self.value(v) for v in tree.get("v", [])]
            return items if kind == "list" else tuple(items)
        if kind == "dict":
            keys, values = tree.get("k", []), tree.get("v", [])
            if len(keys) != len(values):
                raise ArtifactFormatError("dict keys and values differ in number")
            return {self.value(k): self.value(v) for k, v in zip(keys, values, strict=True)}
        if kind == "enum":
            tp = _resolve(tree.get("type"))
            if not issubclass(tp, enum.Enum):
                raise ArtifactFormatError(f"{tree.get('type')} is not an enum")
            try:
                return tp(self.value(tree.get("v")))
            except ValueError as exc:
                raise ArtifactFormatError(str(exc)) from exc
        if kind == "dataclass":
            return self.dataclass(tree)
        if kind == "records":
            return self.records(tree)
        if kind == "constructed":
            tp = _resolve(tree.get("type"))
            if not _constructible(tp) or not isinstance(tree.get("args"), list):
                raise ArtifactFormatError(f"{tree.get('type')} is not a constructible class")
            try:
                return tp(*[self.value(a) for a in tree["args"]])
            except (TypeError, ValueError) as exc:
                raise ArtifactFormatError(f"{tree.get('type')}: {exc}") from exc
        raise ArtifactFormatError(f"unknown value kind {kind!r}")

    def dataclass(self, tree: dict[str, Any]) -> Any:
        tp, fields = _dataclass_fields(tree.get("type"))
        stored = tree.get("f")
        if not isinstance(stored, dict):
            raise ArtifactFormatError(f"{tree.get('type')}: no fields")
        _check_names(tree.get("type"), stored, fields)
        return _build(tp, tree.get("type"), fields, {name: self.value(v) for name, v in stored.items()})

    def records(self, tree: dict[str, Any]) -> list | tuple:
        """The items of a ``records`` tree: each a dataclass built from its fields, an array field a view of
        its column."""
        tp, fields = _dataclass_fields(tree.get("type"))
        n, columns = tree.get("n"), tree.get("f")
        if not isinstance(n, int) or n < 0 or not isinstance(columns, dict):
            raise ArtifactFormatError(f"invalid records of {tree.get('type')}")
        _check_names(tree.get("type"), columns, fields)
        values: dict[str, list[Any]] = {}
        for name, column in columns.items():
            if not isinstance(column, dict):
                raise ArtifactFormatError(f"invalid column {name!r} of {tree.get('type')}")
            if "v" in column:
                stored = column["v"]
                if not isinstance(stored, list) or len(stored) != n:
                    raise ArtifactFormatError(f"column {name!r} of {tree.get('type')} is not of {n} values")
                values[name] = [self.value(v) for v in stored]
                continue
            data, shapes = self.array(column.get("a")), self.array(column.get("s"))
            if data.ndim != 1 or shapes.ndim != 2 or shapes.shape[0] != n or shapes.dtype.kind != "i":
                raise ArtifactFormatError(f"column {name!r} of {tree.get('type')} has invalid shapes")
            if (shapes < 0).any():
                raise ArtifactFormatError(f"column {name!r} of {tree.get('type')} has negative extents")
            sizes = np.prod(shapes, axis=1, dtype=np.int64)
            ends = np.cumsum(sizes)
            if n and int(ends[-1]) != data.size:
                raise ArtifactFormatError(f"column {name!r} of {tree.get('type')}: sizes do not add up")
            starts = ends - sizes
            values[name] = [
                data[a:b].reshape(tuple(shape))
                for a, b, shape in zip(starts.tolist(), ends.tolist(), shapes.tolist(), strict=True)
            ]
        items = [_build(tp, tree.get("type"), fields, {k: v[i] for k, v in values.items()}) for i in range(n)]
        return items if tree.get("c") == "list" else tuple(items)


def _dataclass_fields(name: Any) -> tuple[type, dict[str, dataclasses.Field]]:
    """The dataclass an artifact names (:func:`_resolve`) and its fields by name."""
    tp = _resolve(name)
    if not dataclasses.is_dataclass(tp):
        raise ArtifactFormatError(f"{name} is not a dataclass")
    return tp, {f.name: f for f in dataclasses.fields(tp)}


def _check_names(name: Any, stored: dict[str, Any], fields: dict[str, dataclasses.Field]) -> None:
    unknown = sorted(set(stored) - set(fields))
    if unknown:
        raise ArtifactFormatError(f"{name} has no fields {unknown} in this version")


def _build(tp: type, name: Any, fields: dict[str, dataclasses.Field], values: dict[str, Any]) -> Any:
    """An instance of dataclass ``tp`` from its field values (those not set by ``__init__`` set after it)."""
    init = {k: v for k, v in values.items() if fields[k].init}
    try:
        obj = tp(**init)
    except TypeError as exc:  # a required field this artifact lacks
        raise ArtifactFormatError(f"{name}: {exc}") from exc
    for k, v in values.items():
        if not fields[k].init:
            object.__setattr__(obj, k, v)
    return obj


def loads(data: bytes, expected: type | None = None, *, omit: tuple[str, ...] = ()) -> Any:
    """The value of artifact bytes ``data`` (optionally checked to be an ``expected`` instance; ``omit`` as in
    :func:`load_file`)."""
    return _load(io.BytesIO(data), expected, omit)


def load_file(path: str | Path, expected: type | None = None, *, omit: tuple[str, ...] = ()) -> Any:
    """The value of the artifact in the file at ``path``, read member by member (no copy of the whole file
    in memory). ``omit``: fields of the value (a dataclass) that are not read at all, their members left in
    the archive: they are None (a job's recording as associated, one table of it read: the others None)."""
    return _load(Path(path), expected, omit)


def _omitted(tree: Any, omit: tuple[str, ...]) -> Any:
    """The value ``tree`` with the dataclass fields ``omit`` as None (not read)."""
    if not omit or not isinstance(tree, dict) or tree.get("t") != "dataclass" or not isinstance(tree.get("f"), dict):
        return tree
    return {**tree, "f": {k: (None if k in omit else v) for k, v in tree["f"].items()}}


def _load(source: io.BytesIO | Path, expected: type | None, omit: tuple[str, ...] = ()) -> Any:
    try:
        archive = np.load(source, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise ArtifactFormatError(f"not an {FORMAT} archive ({type(exc).__name__}: {exc})") from exc
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ArtifactFormatError(f"not an {FORMAT} archive (a single array)")
    with archive:
        try:
            if "header" not in archive.files:
                raise ArtifactFormatError(f"not an {FORMAT} archive (no header)")
            header = json.loads(archive["header"].tobytes().decode("utf-8"))
        except (ValueError, UnicodeDecodeError, zipfile.BadZipFile, OSError) as exc:
            raise ArtifactFormatError(f"damaged artifact header ({exc})") from exc
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise ArtifactFormatError(f"not an {FORMAT} archive")
        if header.get("version") != VERSION:
            raise ArtifactFormatError(
                f"artifact format version {header.get('version')!r}; this version reads {VERSION} only"
            )
        try:
            value = _Reader(archive).value(_omitted(header.get("value"), omit))
        except (ValueError, OSError, zipfile.BadZipFile) as exc:
            if isinstance(exc, ArtifactFormatError):
                raise
            raise ArtifactFormatError(f"damaged artifact ({type(exc).__name__}: {exc})") from exc
    if expected is not None and not isinstance(value, expected):
        raise ArtifactFormatError(f"expected a {expected.__qualname__}, found a {type(value).__qualname__}")
    return value
