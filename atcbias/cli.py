"""The ``atcbias`` command line."""

from __future__ import annotations

import typer

app = typer.Typer(help="Estimate and correct ATC surveillance sensor biases.", no_args_is_help=True,
                  add_completion=False)


def _register() -> None:
    from atcbias.commands import register_all

    register_all(app)


_register()

if __name__ == "__main__":
    app()
