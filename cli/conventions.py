"""Conventions every ``atcbias`` command follows (docs/cli.md): results on stdout, progress and messages on
stderr, ``--json`` for machine output, and the exit codes of :data:`EXIT_CODES`."""

from __future__ import annotations

import typer

EXIT_CODES = {
    0: "success",
    1: "failure at run time (a job that failed, a service that is down, an internal error)",
    2: "usage or input error (bad arguments, an invalid recording or options, a recording the estimator "
    "cannot use); the message says what to fix",
}
"""Exit status of ``atcbias`` and what it means (also in ``atcbias --help``)."""

EPILOG = (
    "Exit codes: " + "; ".join(f"{code} {text}" for code, text in EXIT_CODES.items()) + ". Documentation: docs/cli.md."
)


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` on stderr; returns the exception to raise (exit status ``code``)."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)
