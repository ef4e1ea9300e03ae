"""Sub-commands of ``atcbias``; each module owns its commands and exposes ``register(app)``."""

from __future__ import annotations

import importlib

import typer

MODULES = (
    "cli.commands.estimate",
    "cli.commands.check",
    "cli.commands.options",
    "simulator.cli",
    "cli.commands.service",
)


def register_all(app: typer.Typer) -> None:
    for name in MODULES:
        importlib.import_module(name).register(app)
