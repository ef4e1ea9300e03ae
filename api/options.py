"""The estimation options as a pydantic model: the typed ``options`` of ``POST /jobs`` (enums, ranges,
descriptions in the OpenAPI document), their validation, and the option table of ``atcbias options`` and
``docs/options.md``.

The model is built from :class:`estimator.options.EstimationOptions` itself: one field per dataclass field,
with its type (``Literal`` → enum), its default, its attribute docstring as description and the range of
:data:`BOUNDS` (the checks of ``EstimationOptions.__post_init__``, stated for the schema; a test holds the two
to the same limits). Validation is strict: a number must be a JSON number (not a string or a boolean), an integer
option takes no fraction, NaN and ±Infinity are refused, an unknown option is named.

This module imports only pydantic and the estimator (no service package), so the CLI can use it without the
``[service]`` extra.
"""

from __future__ import annotations

import ast
import inspect
import math
import re
import typing
from dataclasses import MISSING, fields
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from estimator.options import EstimationOptions

__all__ = ["BOUNDS", "OptionsError", "OptionsModel", "attribute_docs", "option_table", "validate_options"]

BOUNDS: dict[str, dict[str, float]] = {
    "iterations": {"ge": 1, "le": 20},
    "transponder_delay_sigma_m": {"gt": 0},
    "min_segment_duration_s": {"gt": 0},
    "min_segment_plots": {"ge": 3},
    "segment_significance": {"gt": 0, "lt": 0.5},
    "gof_significance": {"ge": 0, "lt": 0.5},
    "association_window_s": {"ge": 1800},
}
"""Allowed range of the numeric options (pydantic ``ge``/``gt``/``le``/``lt``), as
``EstimationOptions.__post_init__`` enforces them."""


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")
"""A Sphinx role such as :mod:`x` (written as `x` in Markdown)."""


def attribute_docs(cls: type) -> dict[str, str]:
    """``{field: docstring}`` of a class whose fields are documented by a string literal right after them
    (the convention of :mod:`estimator.options`), read from the source; whitespace normalised, reStructuredText
    literals and roles written as Markdown code."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    out: dict[str, str] = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            text = " ".join(inspect.cleandoc(after.value.value).split())
            out[node.target.id] = _ROLE.sub(r"`\1`", text).replace("``", "`")
    return out


def _build_model() -> type[BaseModel]:
    hints = typing.get_type_hints(EstimationOptions)
    docs = attribute_docs(EstimationOptions)
    definitions: dict[str, Any] = {}
    for f in fields(EstimationOptions):
        default = f.default if f.default is not MISSING else None
        bounds: dict[str, Any] = dict(BOUNDS.get(f.name, {}))
        definitions[f.name] = (hints[f.name], Field(default, description=docs.get(f.name), **bounds))
    model: type[BaseModel] = create_model(
        "EstimationOptions",
        __config__=ConfigDict(
            extra="forbid",
            strict=True,
            allow_inf_nan=False,
            json_schema_extra={
                "description": "Options of an estimation run; every field is "
                "optional (its default applies). Unknown options are refused."
            },
        ),
        **definitions,
    )
    return model


OptionsModel: type[BaseModel] = _build_model()
"""Pydantic model of :class:`estimator.options.EstimationOptions` (schema name ``EstimationOptions``)."""


class OptionsError(ValueError):
    """Options that do not validate: ``message`` names every problem, ``details`` lists them
    (``{"errors": [{"option", "message", "value"}], "known": [...]}``)."""

    def __init__(self, message: str, details: dict[str, Any]) -> None:
        super().__init__(message)
        self.message = message
        self.details = details


def _json_value(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)


def validate_options(values: Any) -> dict[str, Any]:
    """The complete options (every field, defaults filled in) of ``values`` (a JSON object or ``None``), as
    ``EstimationOptions.from_dict(...).to_dict()`` gives them; :class:`OptionsError` otherwise."""
    known = [f.name for f in fields(EstimationOptions)]
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise OptionsError("options must be a JSON object", {"errors": [], "known": known})
    try:
        model = OptionsModel.model_validate(values)
    except ValidationError as exc:
        unknown = sorted(str(e["loc"][0]) for e in exc.errors() if e["type"] == "extra_forbidden" and e["loc"])
        errors = []
        for e in exc.errors():
            name = ".".join(str(p) for p in e["loc"]) or "options"
            msg = "unknown option" if e["type"] == "extra_forbidden" else e["msg"]
            errors.append({"option": name, "message": msg, "value": _json_value(e.get("input"))})
        parts = []
        if unknown:
            parts.append(f"unknown option(s): {', '.join(unknown)}; known: {', '.join(known)}")
        parts += [
            f"{e['option']}: {e['message']} (got {e['value']!r})" for e in errors if e["message"] != "unknown option"
        ]
        raise OptionsError("invalid options: " + "; ".join(parts), {"errors": errors, "known": known}) from None
    try:
        return EstimationOptions.from_dict(model.model_dump()).to_dict()
    except (ValueError, TypeError) as exc:  # a check of the estimator that BOUNDS does not state
        raise OptionsError(f"invalid options: {exc}", {"errors": [], "known": known}) from exc


def _allowed(schema: dict[str, Any]) -> str:
    if "enum" in schema:
        return " | ".join(str(v) for v in schema["enum"])
    if schema.get("type") == "boolean":
        return "true | false"
    low = (
        f"≥ {schema['minimum']}"
        if "minimum" in schema
        else f"> {schema['exclusiveMinimum']}"
        if "exclusiveMinimum" in schema
        else None
    )
    high = (
        f"≤ {schema['maximum']}"
        if "maximum" in schema
        else f"< {schema['exclusiveMaximum']}"
        if "exclusiveMaximum" in schema
        else None
    )
    return ", ".join(p for p in (low, high) if p) or "any"


def option_table() -> list[dict[str, Any]]:
    """One row per option: ``name``, ``type`` (JSON type), ``default``, ``allowed`` (enum or range as text),
    ``description`` — what ``atcbias options`` prints and ``docs/options.md`` lists."""
    schema = OptionsModel.model_json_schema()
    rows = []
    for name, prop in schema["properties"].items():
        kind = prop.get("type") or ("string" if "enum" in prop else "any")
        rows.append(
            {
                "name": name,
                "type": kind,
                "default": prop.get("default"),
                "allowed": _allowed(prop),
                "description": prop.get("description") or "",
            }
        )
    return rows
