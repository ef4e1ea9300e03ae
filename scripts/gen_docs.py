"""Write the generated parts of ``docs/`` (``make docs``); ``--check`` only reports what is out of date.

    python scripts/gen_docs.py            # rewrite docs/openapi.json and the generated sections
    python scripts/gen_docs.py --check    # exit 1 and name the stale files (CI runs this through tests/docs)

Generated, from the code that defines them:

- ``docs/openapi.json``: the API's OpenAPI document (:func:`api.openapi.build_openapi`);
- sections between ``<!-- BEGIN GENERATED: name -->`` and ``<!-- END GENERATED: name -->`` in the Markdown
  files: ``options`` (:class:`estimator.options.EstimationOptions` through :func:`api.options.option_table`),
  ``settings`` (:class:`atcbias.settings.Settings`), ``report-fields`` (the result models of
  :mod:`api.schemas`), ``error-codes`` and ``route-errors`` (:data:`api.errors.HTTP_STATUS`,
  :data:`api.openapi.ROUTE_ERRORS`), ``plausible`` and ``columns`` (:mod:`recording.tables`) and
  ``exit-codes`` (:data:`cli.conventions.EXIT_CODES`).
"""

from __future__ import annotations

import json
import re
import sys
import tempfile
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MARKER = re.compile(
    r"(<!-- BEGIN GENERATED: (?P<name>[a-z-]+) -->\n)(?P<body>.*?)(<!-- END GENERATED: (?P=name) -->)", re.DOTALL
)


def _cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(head: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def openapi_document() -> str:
    """``docs/openapi.json``: the document of an app with default settings (no file of it is touched)."""
    from api.app import create_app
    from atcbias.settings import Settings

    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(Settings(_env_file=None, data_dir=Path(tmp)))  # type: ignore[call-arg]
        return json.dumps(app.openapi(), indent=2, ensure_ascii=False) + "\n"


def options_section() -> str:
    from api.options import option_table

    return table(
        ["option", "type", "default", "allowed", "meaning"],
        [
            [f"`{r['name']}`", r["type"], f"`{json.dumps(r['default'])}`", r["allowed"], r["description"]]
            for r in option_table()
        ],
    )


SETTING_NOTES = {
    "s3_region": "Region of the S3 store (empty: the client's default).",
    "s3_access_key_id": "Access key of the S3 store (empty: the client's default credentials chain).",
    "s3_secret_access_key": "Secret key of the S3 store.",
    "task_retry_backoff_s": "First retry delay of a task after a transient failure; doubles with each retry.",
    "worker_pool": "Celery pool of `atcbias worker`: `prefork`, `solo` or `threads`.",
    "log_level": "Log level of the service processes: `debug`, `info`, `warning`, `error`.",
}
"""Descriptions of the settings that carry no docstring in :mod:`atcbias.settings`."""


def settings_section() -> str:
    from api.options import attribute_docs
    from atcbias.settings import Settings

    docs = {**SETTING_NOTES, **attribute_docs(Settings)}
    rows = []
    for name, field in Settings.model_fields.items():
        default = field.get_default(call_default_factory=True)
        shown = (
            ""
            if default is None or default == []
            else json.dumps(default)
            if isinstance(default, bool)
            else ",".join(default)
            if isinstance(default, list)
            else str(default)
        )
        rows.append(
            [
                f"`ATCBIAS_{name.upper()}`",
                _field_type(field.annotation),
                f"`{shown}`" if shown else "",
                docs.get(name, ""),
            ]
        )
    return table(["variable", "type", "default", "meaning"], rows)


def _field_type(annotation: Any) -> str:
    args = typing.get_args(annotation)
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        refs = re.findall(r"#/components/schemas/(\w+)", str(annotation.__metadata__))
        return refs[0] if refs else _field_type(args[0])
    if origin is typing.Literal:
        return " | ".join(str(a) for a in args)
    if args and origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " or ".join(_field_type(a) for a in args if a is not type(None)) + (
            " or null" if type(None) in args else ""
        )
    if args:
        return f"{getattr(origin, '__name__', str(origin))}[{', '.join(_field_type(a) for a in args)}]"
    return {float: "number", int: "integer", str: "string", bool: "boolean", Path: "path"}.get(
        annotation, getattr(annotation, "__name__", str(annotation))
    )


def report_fields_section() -> str:
    from api import schemas

    out = []
    for model in (
        schemas.ReportOut,
        schemas.RecordingSummary,
        schemas.AtmosphereBlock,
        schemas.AtmosphereParameter,
        schemas.SensorRow,
        schemas.Noise,
        schemas.Accuracy,
        schemas.AdsbAccuracy,
        schemas.ChannelAccuracy,
        schemas.ResidualStats,
        schemas.TargetRow,
        schemas.CellRow,
        schemas.Term,
        schemas.ChangeAlerts,
        schemas.ChangeSensor,
        schemas.ChangeAlert,
        schemas.EstimateRef,
        schemas.ChangeTest,
        schemas.Diagnostics,
        schemas.PassRecord,
        schemas.IngestOut,
        schemas.FileIngestOut,
        schemas.IngestWarning,
    ):
        doc = " ".join((model.__doc__ or "").split()).replace("``", "`")
        out.append(f"#### `{model.__name__}`\n\n" + (f"{doc}\n\n" if doc else ""))
        out.append(
            table(
                ["field", "type", "meaning"],
                [
                    [f"`{name}`", _field_type(f.annotation), f.description or ""]
                    for name, f in model.model_fields.items()
                ],
            )
        )
        out.append("\n")
    return "".join(out).rstrip("\n") + "\n"


def error_codes_section() -> str:
    from api.errors import HTTP_STATUS

    return table(["code", "HTTP status"], [[f"`{code.value}`", status] for code, status in HTTP_STATUS.items()])


def route_errors_section() -> str:
    from api.openapi import ROUTE_ERRORS

    return table(
        ["route", "error statuses (codes)"],
        [
            [
                f"`{method.upper()} {path}`",
                "; ".join(f"{status} ({', '.join(codes)})" for status, codes in sorted(errors.items())),
            ]
            for (method, path), errors in ROUTE_ERRORS.items()
        ],
    )


def plausible_section() -> str:
    from recording.tables import PLAUSIBLE

    return table(["column", "accepted values"], [[f"`{c}`", v] for c, v in PLAUSIBLE.items()])


def columns_section() -> str:
    from recording.tables import OPTIONAL_COLUMNS, REQUIRED_COLUMNS, TABLE_COLUMNS

    return table(
        ["table", "required columns", "optional columns"],
        [
            [
                f"`{kind}`",
                ", ".join(f"`{c}`" for c in REQUIRED_COLUMNS[kind]),
                ", ".join(
                    f"`{c}`"
                    for c in dict.fromkeys((*TABLE_COLUMNS[kind], *OPTIONAL_COLUMNS[kind]))
                    if c not in REQUIRED_COLUMNS[kind]
                ),
            ]
            for kind in TABLE_COLUMNS
        ],
    )


def exit_codes_section() -> str:
    from cli.conventions import EXIT_CODES

    return table(["exit status", "meaning"], [[code, text] for code, text in EXIT_CODES.items()])


SECTIONS: dict[str, Callable[[], str]] = {
    "options": options_section,
    "settings": settings_section,
    "report-fields": report_fields_section,
    "error-codes": error_codes_section,
    "route-errors": route_errors_section,
    "plausible": plausible_section,
    "columns": columns_section,
    "exit-codes": exit_codes_section,
}


def render_markdown(text: str) -> str:
    """``text`` with every generated section rewritten (an unknown section name raises KeyError)."""
    return MARKER.sub(lambda m: m.group(1) + SECTIONS[m.group("name")]() + m.group(4), text)


def expected() -> dict[Path, str]:
    """Every generated file's intended content: ``docs/openapi.json`` and the Markdown files with sections."""
    out = {DOCS / "openapi.json": openapi_document()}
    for path in sorted(DOCS.glob("*.md")):
        text = path.read_text(encoding="utf-8")
        if MARKER.search(text):
            out[path] = render_markdown(text)
    return out


def stale() -> list[Path]:
    """The generated files whose content differs from :func:`expected`."""
    return [p for p, text in expected().items() if not p.exists() or p.read_text(encoding="utf-8") != text]


def main(argv: list[str]) -> int:
    if "--check" in argv:
        bad = stale()
        for p in bad:
            print(f"out of date: {p.relative_to(ROOT)} (run: make docs)", file=sys.stderr)
        return 1 if bad else 0
    for path, text in expected().items():
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
