"""``atcbias options``: the estimation options (``--options`` of ``estimate``, ``options`` of ``POST /jobs``)
with type, default, allowed values and description."""

from __future__ import annotations

import json
import textwrap

import typer

from cli.conventions import EPILOG


def format_options(rows: list[dict]) -> str:
    """The option table as text: one block per option (name, type, default, allowed values, description)."""
    lines = []
    for r in rows:
        lines.append(f"{r['name']}  ({r['type']}, default {json.dumps(r['default'])}; allowed: {r['allowed']})")
        lines += textwrap.wrap(r["description"], width=100, initial_indent="    ", subsequent_indent="    ")
    return "\n".join(lines)


def options_command(as_json: bool = typer.Option(False, "--json", help="the table as a JSON array")) -> None:
    """List the estimation options with their defaults, allowed values and descriptions."""
    from api.options import option_table

    rows = option_table()
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    typer.echo(format_options(rows))
    typer.echo(
        '\nPass them as JSON: atcbias estimate DIR --options \'{"mode": "joint"}\', or as "options" of POST /jobs.',
        err=True,
    )


def register(app: typer.Typer) -> None:
    app.command("options", epilog=EPILOG)(options_command)
