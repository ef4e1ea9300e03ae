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


SERVICE_EXTRA_MODULES = frozenset(
    {"fastapi", "uvicorn", "multipart", "celery", "kombu", "redis", "sqlalchemy", "alembic", "psycopg", "httpx"}
    | {"pydantic_settings", "prometheus_client", "fastapi_offline", "boto3", "botocore"}
)
"""Top-level modules of the ``[service]`` and ``[s3]`` extras: a command that needs one that is missing says which
extra to install instead of showing a traceback."""


def user_error_of(exc: BaseException) -> tuple[str, int] | None:
    """The one-line message and exit status for an exception that is the user's set-up, not a bug: a missing
    extra (exit 2) or a database that does not answer (exit 1, docs/cli.md); None for anything else."""
    if isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] in SERVICE_EXTRA_MODULES:
        extra = "s3" if (exc.name or "").startswith(("boto3", "botocore")) else "service"
        return (
            f"this command needs the [{extra}] extra, which is not installed (no module {exc.name!r}): "
            f"pip install 'atc-bias-estimator[{extra}]'",
            2,
        )
    if type(exc).__name__ == "OperationalError" and type(exc).__module__.split(".")[0] in ("sqlalchemy", "psycopg"):
        reason = str(getattr(exc, "orig", None) or exc).strip().splitlines()[0]
        return f"the database does not answer (ATCBIAS_DATABASE_URL): {reason}", 1
    return None


class CommandLine(typer.Typer):
    """The ``atcbias`` application: a set-up problem (:func:`user_error_of`) ends as one ``error:`` line."""

    def __call__(self, *args, **kwargs):
        try:
            return super().__call__(*args, **kwargs)
        except Exception as exc:
            known = user_error_of(exc)
            if known is None:
                raise
            typer.echo(f"error: {known[0]}", err=True)
            raise SystemExit(known[1]) from None


app = CommandLine(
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
