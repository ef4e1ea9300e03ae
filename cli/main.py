"""The ``atcbias`` command line (console script ``atcbias = cli.main:app``; also ``python -m cli.main``).

Conventions of every command (docs/cli.md): results on stdout, progress and messages on stderr; ``--json``
where a command has machine output; exit codes :data:`cli.conventions.EXIT_CODES`.
"""

from __future__ import annotations

import typer

from cli.commands import register_all
from cli.conventions import EPILOG, EXIT_CODES

__all__ = ["EXIT_CODES", "app", "version"]

SERVICE_COMMANDS = ("api", "worker", "serve")
"""Commands whose process logs as ATCBIAS_LOG_FORMAT / ATCBIAS_LOG_LEVEL say."""


def version() -> str:
    """The installed version of the product, or ``unknown`` when run from a source tree without metadata."""
    from importlib import metadata

    try:
        return metadata.version("atc-bias-estimator")
    except metadata.PackageNotFoundError:
        return "unknown (source tree without package metadata)"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"atcbias {version()}")
        raise typer.Exit(0)


app = typer.Typer(
    help="Estimate and correct ATC surveillance sensor biases.",
    no_args_is_help=True,
    add_completion=False,
    epilog=EPILOG,
    rich_markup_mode=None,
)


@app.callback()
def main(
    ctx: typer.Context,
    show_version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Estimate and correct ATC surveillance sensor biases (radar, ADS-B, WAM) from recordings of traffic."""
    if ctx.invoked_subcommand in SERVICE_COMMANDS:
        from api.logs import configure_logging
        from atcbias.settings import get_settings

        settings = get_settings()
        configure_logging(settings.log_level, settings.log_format)


register_all(app)

if __name__ == "__main__":
    app()
