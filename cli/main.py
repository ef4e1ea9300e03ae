"""The ``atcbias`` command line (console script ``atcbias = cli.main:app``; also ``python -m cli.main``)."""

from __future__ import annotations

import typer

from cli.commands import register_all

app = typer.Typer(help="Estimate and correct ATC surveillance sensor biases.", no_args_is_help=True,
                  add_completion=False)
register_all(app)

if __name__ == "__main__":
    app()
