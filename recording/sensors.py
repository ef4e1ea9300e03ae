"""``sensors.json``: the sensor configuration of a recording (shared/contract/recording.md).

The file is checked strictly: unknown keys, wrong types (a string where a number belongs, ``true`` where an
integer belongs), non-finite numbers and duplicate keys are all errors, each a :class:`RecordingError` whose
``column`` is the JSON path of the offending value (``sensors[2].channels``). A typo must never silently drop a
setting.

Rules beyond the types:

- ``sensors`` is a non-empty list; sensor ids are non-empty, without surrounding white space, unique.
- ``kind`` is ``radar``, ``adsb`` or ``wam``; each kind accepts only its own keys.
- radar: ``lat_deg`` in [-90, 90], ``lon_deg`` in [-180, 180], ``alt_m`` (site height above the ellipsoid,
  metres) and ``rotation_period_s`` > 0 are required; ``channels`` is a non-empty list of distinct values from
  {psr, ssr, modes}; ``noise`` keys must be among the radar's channels, each with ``range_m`` > 0 and
  ``azimuth_deg`` > 0.
- wam: ``cell_size_m`` > 0, default 20000.
- ``sac``/``sic`` are integers 0..255, given together or not at all; the (sac, sic) pairs are unique.
- ``projection_center`` (``lat_deg``, ``lon_deg``) defaults to the mean of the radar sites (latitudes
  averaged, longitudes averaged after unwrapping them around the first site so that sites either side of the
  antimeridian average correctly); without radars it is required.
- ``date`` is an ISO calendar date ``YYYY-MM-DD`` from :data:`DATE_RANGE` (1970-01-01 to 2099-12-31: the
  years that measurement times may have without a date, and far from the calendar's ends, so that the date
  +- 2 days of the time check is always a valid date).
- ``days`` (the UTC days from ``date`` that the data spans, default 1) is an integer in 1..:data:`MAX_DAYS`,
  given only with ``date``: the table files' time check spans them (a week of tables beside raw ASTERIX is
  one recording; ASTERIX times count from ``date`` on whatever ``days``).
- hostile input: at most :data:`MAX_BYTES` (1 MiB), arrays and objects nested at most :data:`MAX_DEPTH` (32)
  deep and number literals of at most :data:`MAX_NUMBER_DIGITS` (100) characters, checked before or while
  parsing; anything else the JSON parser cannot take is a :class:`RecordingError` too, never an uncaught
  exception.
- ``geoid_undulation_m`` (geoid height above the ellipsoid over the area, metres) in [-120, 120], default 0.
- ``atmosphere``: ``qnh_hpa`` in [900, 1100] (default 1013.25) and ``temperature_deviation_k`` (offset from
  the ISA temperature profile) in [-60, 60] (default 0); absent: the ISA standard day.
"""

from __future__ import annotations

import datetime as _dt
import difflib
import json
import math
import re
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from estimator.types import ISA, AdsbSensor, Atmosphere, ChannelNoise, RadarSite, SensorSetup, WamSensor

from .errors import RecordingError, raise_collected

__all__ = ["load_sensors", "parse_sensors", "sensors_to_json", "write_sensors_json"]

SENSORS_FILENAME = "sensors.json"
KINDS = ("radar", "adsb", "wam")


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class _Center(_Strict):
    lat_deg: float = Field(ge=-90.0, le=90.0)
    lon_deg: float = Field(ge=-180.0, le=180.0)


class _Noise(_Strict):
    range_m: float = Field(gt=0.0)
    azimuth_deg: float = Field(gt=0.0)


class _SensorBase(_Strict):
    id: str = Field(min_length=1)
    sac: int | None = Field(default=None, ge=0, le=255)
    sic: int | None = Field(default=None, ge=0, le=255)


class _Radar(_SensorBase):
    kind: Literal["radar"]
    lat_deg: float = Field(ge=-90.0, le=90.0)
    lon_deg: float = Field(ge=-180.0, le=180.0)
    alt_m: float
    rotation_period_s: float = Field(gt=0.0)
    channels: list[Literal["psr", "ssr", "modes"]] = Field(min_length=1)
    noise: dict[str, _Noise] | None = None


class _Adsb(_SensorBase):
    kind: Literal["adsb"]


class _Wam(_SensorBase):
    kind: Literal["wam"]
    cell_size_m: float = Field(default=20_000.0, gt=0.0)


_MODELS: dict[str, type[_SensorBase]] = {"radar": _Radar, "adsb": _Adsb, "wam": _Wam}
_KIND_OF: dict[type[BaseModel], str] = {m: k for k, m in _MODELS.items()}


class _Atmosphere(_Strict):
    qnh_hpa: float = Field(default=ISA.qnh_hpa, ge=900.0, le=1100.0)
    temperature_deviation_k: float = Field(default=ISA.temperature_deviation_k, ge=-60.0, le=60.0)


MAX_DAYS = 31
"""Most UTC days a recording's ``days`` may span."""


class _File(_Strict):
    projection_center: _Center | None = None
    date: str | None = None
    days: int | None = Field(default=None, ge=1, le=MAX_DAYS)
    geoid_undulation_m: float = Field(default=0.0, ge=-120.0, le=120.0)
    atmosphere: _Atmosphere | None = None
    sensors: list[Any] = Field(min_length=1)


# --------------------------------------------------------------------------------------------
# Error formatting
# --------------------------------------------------------------------------------------------


def _path(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _allowed_keys(model: type[BaseModel]) -> list[str]:
    return list(model.model_fields)


def _model_at(loc: tuple, sensor_model: type[BaseModel] | None) -> type[BaseModel] | None:
    """The model whose keys are allowed at the parent of ``loc`` (for unknown-key hints)."""
    parent = loc[:-1]
    if parent == ():
        return _File
    if parent == ("projection_center",):
        return _Center
    if parent == ("atmosphere",):
        return _Atmosphere
    if len(parent) == 2 and parent[0] == "sensors":
        return sensor_model
    if len(parent) == 4 and parent[0] == "sensors" and parent[2] == "noise":
        return _Noise
    return None


def _reason(err: dict, sensor_model: type[BaseModel] | None = None) -> str:
    kind = err["type"]
    loc = tuple(err["loc"])
    if kind == "extra_forbidden":
        key = str(loc[-1])
        model = _model_at(loc, sensor_model)
        text = f"unknown key {key!r}"
        if model is not None:
            allowed = _allowed_keys(model)
            close = difflib.get_close_matches(key, allowed, n=1)
            if close:
                text += f" (did you mean {close[0]!r}?)"
            what = f"a {_KIND_OF[model]} sensor" if model in _KIND_OF else "this object"
            text += f"; the keys of {what} are: {', '.join(allowed)}"
        return text
    if kind == "missing":
        return "required key is missing"
    msg = err["msg"]
    if msg.startswith("Input should be"):
        msg = "must be" + msg[len("Input should be") :]
    elif msg.startswith("Value should"):
        msg = "must" + msg[len("Value should") :]
    value = err.get("input")
    if isinstance(value, (dict, list)):
        return msg
    return f"{msg}, got {json.dumps(value) if _jsonable(value) else repr(value)}"


def _jsonable(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
        return True
    except (TypeError, ValueError):
        return False


def _pydantic_errors(
    exc: ValidationError, filename: str, prefix: tuple = (), sensor_model: type[BaseModel] | None = None
) -> list[RecordingError]:
    out = []
    for err in exc.errors():
        loc = prefix + tuple(err["loc"])
        err = dict(err, loc=loc)
        out.append(RecordingError(filename, _reason(err, sensor_model), column=_path(loc)))
    return out


# --------------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------------


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    dups = []
    for k, v in pairs:
        if k in out:
            dups.append(k)
        out[k] = v
    if dups:
        raise _DuplicateKey(dups[0])
    return out


class _DuplicateKey(Exception):
    def __init__(self, key: str) -> None:
        self.key = key


MAX_BYTES = 1 << 20
"""Largest ``sensors.json`` accepted (octets): a national network of a few hundred sensors needs < 200 KB."""
MAX_DEPTH = 32
"""Deepest nesting of arrays and objects accepted (the contract needs 5: sensors[i].noise.psr)."""
MAX_NUMBER_DIGITS = 100
"""Longest number literal accepted (characters)."""

_STRING_RE = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)


def _check_shape(text: str, filename: str) -> None:
    """Size and nesting depth, checked before parsing (a deep document would exhaust the parser's stack).

    Depth is counted on the text with string literals blanked out: ``cumsum([ or {  minus  ] or })``.
    """
    size = len(text.encode("utf-8", "surrogatepass")) if len(text) * 4 > MAX_BYTES else len(text)
    if size > MAX_BYTES:
        raise RecordingError(
            filename, f"the file has {size} bytes; a sensors.json may have at most {MAX_BYTES} (1 MiB)"
        )
    bare = _STRING_RE.sub('""', text).encode("utf-8", "surrogatepass")
    b = np.frombuffer(bare, dtype=np.uint8)
    step = ((b == ord("[")) | (b == ord("{"))).astype(np.int32) - ((b == ord("]")) | (b == ord("}")))
    depth = np.cumsum(step)
    if depth.size and depth.max() > MAX_DEPTH:
        k = int(np.argmax(depth > MAX_DEPTH))
        line = int(np.count_nonzero(b[:k] == 10)) + 1
        raise RecordingError(
            filename,
            f"arrays and objects nested more than {MAX_DEPTH} deep; a sensors.json needs at most 5 levels",
            line=line,
        )


def _number(kind):
    def parse(literal: str):
        if len(literal) > MAX_NUMBER_DIGITS:
            raise _BadNumber(literal)
        return kind(literal)

    return parse


class _BadNumber(Exception):
    def __init__(self, literal: str) -> None:
        self.literal = literal


def _decode(data: bytes | str | dict, filename: str) -> Any:
    if isinstance(data, dict):
        try:  # normalise tuples to lists and reject what JSON cannot hold, as if read from a file
            text = json.dumps(data)
        except TypeError as exc:
            raise RecordingError(filename, f"not representable as JSON: {exc}") from None
        except (RecursionError, ValueError) as exc:
            raise RecordingError(
                filename, f"not representable as JSON: {type(exc).__name__}: {str(exc)[:200]}"
            ) from None
    elif isinstance(data, bytes):
        if len(data) > MAX_BYTES:
            raise RecordingError(
                filename, f"the file has {len(data)} bytes; a sensors.json may have at most {MAX_BYTES} (1 MiB)"
            )
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise RecordingError(filename, f"not UTF-8 text (byte {exc.start})", offset=exc.start) from None
    elif isinstance(data, str):
        text = data
    else:
        raise TypeError(f"parse_sensors takes bytes, str or dict, not {type(data).__name__}")
    _check_shape(text, filename)
    try:
        return json.loads(
            text, object_pairs_hook=_no_duplicate_keys, parse_int=_number(int), parse_float=_number(float)
        )
    except json.JSONDecodeError as exc:
        raise RecordingError(
            filename, f"invalid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})", line=exc.lineno
        ) from None
    except _DuplicateKey as exc:
        raise RecordingError(filename, f"key {exc.key!r} appears twice in one object; keep one") from None
    except _BadNumber as exc:
        raise RecordingError(
            filename,
            f"a number of {len(exc.literal)} characters ({exc.literal[:20]}...); numbers "
            f"may have at most {MAX_NUMBER_DIGITS}",
        ) from None
    except (RecursionError, ValueError) as exc:  # not expected after the checks above; never uncaught
        raise RecordingError(filename, f"cannot parse the JSON: {type(exc).__name__}: {str(exc)[:200]}") from None


_DATE_RE = re.compile(r"^\d{4}-\d{2}-\d{2}$")
DATE_RANGE = (_dt.date(1970, 1, 1), _dt.date(2099, 12, 31))
"""First and last accepted ``date`` (inclusive)."""


def _date_problem(date: str) -> str | None:
    """What is wrong with a sensors.json ``date``, or None."""
    lo, hi = DATE_RANGE
    between = f"between {lo.isoformat()} and {hi.isoformat()}"
    try:
        day = _dt.date.fromisoformat(date) if _DATE_RE.match(date) else None
    except ValueError:
        day = None
    if day is None:
        return f"must be an ISO date YYYY-MM-DD {between}, got {json.dumps(date)}"
    if not lo <= day <= hi:
        return f"must be a date {between} (the UTC day of the data), got {json.dumps(date)}"
    return None


def _mean_site(radars: list[_Radar]) -> tuple[float, float]:
    lat = sum(r.lat_deg for r in radars) / len(radars)
    lon0 = radars[0].lon_deg
    lons = [lon0 + ((r.lon_deg - lon0 + 180.0) % 360.0 - 180.0) for r in radars]
    lon = sum(lons) / len(lons)
    if not -180.0 <= lon <= 180.0:
        lon = (lon + 180.0) % 360.0 - 180.0
    return (lat, lon)


def parse_sensors(data: bytes | str | dict, filename: str = SENSORS_FILENAME) -> SensorSetup:
    """Parse and check a ``sensors.json`` document (bytes, text or an already decoded dict).

    Raises :class:`RecordingError` (one problem) or :class:`~recording.errors.RecordingErrors` (several), each
    with ``file=filename`` and ``column`` = the JSON path of the offending value.
    """
    doc = _decode(data, filename)
    if not isinstance(doc, dict):
        raise RecordingError(filename, f"must be a JSON object with a 'sensors' list, got {type(doc).__name__}")
    try:
        top = _File.model_validate(doc)
    except ValidationError as exc:
        errors = _pydantic_errors(exc, filename)
        # also check the sensors that could be read, to show as much as possible at once
        sensors = doc.get("sensors")
        if isinstance(sensors, list):
            errors += _check_sensor_list(sensors, filename)[1]
        raise_collected(errors)
        raise AssertionError("unreachable")  # pragma: no cover
    sensors, errors = _check_sensor_list(top.sensors, filename)

    center = top.projection_center
    date = top.date
    problem = None if date is None else _date_problem(date)
    if problem is not None:
        errors.append(RecordingError(filename, problem, column="date"))
    if top.days is not None and date is None:
        errors.append(RecordingError(filename, "needs `date`, the first of the UTC days the data spans", column="days"))
    radars = [s for s in sensors if isinstance(s, _Radar)]
    if center is None:
        if not any(isinstance(item, dict) and item.get("kind") == "radar" for item in top.sensors):
            errors.append(
                RecordingError(
                    filename,
                    "required when there are no radars (the default is the mean of the radar sites)",
                    column="projection_center",
                )
            )
    raise_collected(errors)

    if center is not None:
        pc = (float(center.lat_deg), float(center.lon_deg))
    else:
        pc = _mean_site(radars)
    return SensorSetup(
        projection_center=pc,
        radars=tuple(
            RadarSite(
                id=s.id,
                lat_deg=float(s.lat_deg),
                lon_deg=float(s.lon_deg),
                alt_m=float(s.alt_m),
                rotation_period_s=float(s.rotation_period_s),
                channels=tuple(s.channels),
                noise={
                    ch: ChannelNoise(range_m=float(n.range_m), azimuth_deg=float(n.azimuth_deg))
                    for ch, n in (s.noise or {}).items()
                },
                sac=s.sac,
                sic=s.sic,
            )
            for s in radars
        ),
        adsb=tuple(AdsbSensor(id=s.id, sac=s.sac, sic=s.sic) for s in sensors if isinstance(s, _Adsb)),
        wam=tuple(
            WamSensor(id=s.id, sac=s.sac, sic=s.sic, cell_size_m=float(s.cell_size_m))
            for s in sensors
            if isinstance(s, _Wam)
        ),
        date=date,
        days=top.days or 1,
        atmosphere=(
            Atmosphere(
                qnh_hpa=float(top.atmosphere.qnh_hpa),
                temperature_deviation_k=float(top.atmosphere.temperature_deviation_k),
            )
            if top.atmosphere is not None
            else ISA
        ),
        geoid_undulation_m=float(top.geoid_undulation_m),
    )


def _check_sensor_list(raw: list, filename: str) -> tuple[list[_SensorBase], list[RecordingError]]:
    """Validate each sensor with the model of its kind, then the rules across sensors."""
    errors: list[RecordingError] = []
    sensors: list[_SensorBase] = []
    where: list[int] = []
    for i, item in enumerate(raw):
        col = f"sensors[{i}]"
        if not isinstance(item, dict):
            errors.append(RecordingError(filename, f"must be an object, got {json.dumps(item)}", column=col))
            continue
        kind = item.get("kind")
        if kind is None:
            errors.append(
                RecordingError(filename, "required key is missing (radar, adsb or wam)", column=col + ".kind")
            )
            continue
        if kind not in KINDS:
            errors.append(
                RecordingError(
                    filename, f"must be one of radar, adsb, wam, got {json.dumps(kind)}", column=col + ".kind"
                )
            )
            continue
        model = _MODELS[kind]
        try:
            s = model.model_validate(item)
        except ValidationError as exc:
            errors += _pydantic_errors(exc, filename, ("sensors", i), model)
            continue
        errors += _check_one(s, i, filename)
        sensors.append(s)
        where.append(i)

    # rules across sensors (ids, sac/sic pairs)
    seen_id: dict[str, int] = {}
    seen_pair: dict[tuple[int, int], int] = {}
    for s, i in zip(sensors, where):
        if s.id in seen_id:
            errors.append(
                RecordingError(
                    filename,
                    f"sensor id {s.id!r} is already used by sensors[{seen_id[s.id]}]; ids must be unique",
                    column=f"sensors[{i}].id",
                )
            )
        else:
            seen_id[s.id] = i
        if s.sac is not None and s.sic is not None:
            pair = (s.sac, s.sic)
            if pair in seen_pair:
                j = seen_pair[pair]
                errors.append(
                    RecordingError(
                        filename,
                        f"(sac, sic) = ({s.sac}, {s.sic}) is already used by sensors[{j}]; "
                        "binary formats could not tell the two sensors apart",
                        column=f"sensors[{i}].sic",
                    )
                )
            else:
                seen_pair[pair] = i
    errors.sort(key=lambda e: _sort_key(e.column))
    return sensors, errors


def _sort_key(column: str | None) -> tuple:
    m = re.match(r"sensors\[(\d+)\]", column or "")
    return (int(m.group(1)) if m else -1, column or "")


def _check_one(s: _SensorBase, i: int, filename: str) -> list[RecordingError]:
    col = f"sensors[{i}]"
    errors = []
    if s.id != s.id.strip():
        errors.append(
            RecordingError(filename, f"sensor id {s.id!r} must not start or end with white space", column=col + ".id")
        )
    if (s.sac is None) != (s.sic is None):
        given, missing = ("sac", "sic") if s.sic is None else ("sic", "sac")
        errors.append(
            RecordingError(
                filename, f"{given} is given without {missing}; give both or neither", column=f"{col}.{missing}"
            )
        )
    if isinstance(s, _Radar):
        seen = set()
        for k, ch in enumerate(s.channels):
            if ch in seen:
                errors.append(
                    RecordingError(filename, f"channel {ch!r} is listed twice", column=f"{col}.channels[{k}]")
                )
            seen.add(ch)
        for ch in s.noise or {}:
            if ch not in s.channels:
                errors.append(
                    RecordingError(
                        filename,
                        f"noise given for channel {ch!r}, which is not among this radar's channels "
                        f"({', '.join(s.channels)})",
                        column=f"{col}.noise.{ch}",
                    )
                )
    return errors


def load_sensors(path: str | Path) -> SensorSetup:
    """Read and check ``sensors.json`` at ``path`` (errors name the file by its base name)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)  # a larger file is refused without reading it all
    except FileNotFoundError:
        raise RecordingError(path.name, "file not found") from None
    except IsADirectoryError:
        raise RecordingError(path.name, "is a directory, not a sensors.json file") from None
    if len(data) > MAX_BYTES:
        raise RecordingError(
            path.name, f"the file has more than {MAX_BYTES} bytes; a sensors.json may have at most {MAX_BYTES} (1 MiB)"
        )
    return parse_sensors(data, filename=path.name)


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------


def _num(x: float) -> float | int:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write non-finite number {x} to sensors.json")
    return x


def sensors_to_json(setup: SensorSetup) -> dict:
    """The ``sensors.json`` document of ``setup`` (``parse_sensors(sensors_to_json(s)) == s``)."""

    def ids(s) -> dict:
        d = {}
        if s.sac is not None:
            d["sac"] = int(s.sac)
        if s.sic is not None:
            d["sic"] = int(s.sic)
        return d

    sensors: list[dict] = []
    for r in setup.radars:
        d: dict[str, Any] = {
            "id": r.id,
            "kind": "radar",
            "lat_deg": _num(r.lat_deg),
            "lon_deg": _num(r.lon_deg),
            "alt_m": _num(r.alt_m),
            "rotation_period_s": _num(r.rotation_period_s),
            "channels": list(r.channels),
        }
        d.update(ids(r))
        if r.noise:
            d["noise"] = {
                ch: {"range_m": _num(n.range_m), "azimuth_deg": _num(n.azimuth_deg)} for ch, n in r.noise.items()
            }
        sensors.append(d)
    for a in setup.adsb:
        sensors.append({"id": a.id, "kind": "adsb", **ids(a)})
    for w in setup.wam:
        sensors.append({"id": w.id, "kind": "wam", **ids(w), "cell_size_m": _num(w.cell_size_m)})
    doc: dict[str, Any] = {
        "projection_center": {"lat_deg": _num(setup.projection_center[0]), "lon_deg": _num(setup.projection_center[1])},
    }
    if setup.date is not None:
        doc["date"] = setup.date
        if setup.days != 1:
            doc["days"] = setup.days
    if setup.geoid_undulation_m != 0.0:
        doc["geoid_undulation_m"] = _num(setup.geoid_undulation_m)
    if setup.atmosphere != ISA:
        doc["atmosphere"] = {
            "qnh_hpa": _num(setup.atmosphere.qnh_hpa),
            "temperature_deviation_k": _num(setup.atmosphere.temperature_deviation_k),
        }
    doc["sensors"] = sensors
    return doc


def write_sensors_json(setup: SensorSetup, path: str | Path) -> Path:
    """Write ``setup`` as ``sensors.json`` to ``path`` (floats at full precision); returns the path.

    The document is checked with :func:`parse_sensors` first, so an invalid setup (duplicate ids, noise for a
    channel the radar lacks, ...) raises :class:`RecordingError` instead of producing a file that cannot be read.
    """
    path = Path(path)
    doc = sensors_to_json(setup)
    parse_sensors(doc, filename=path.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    return path
