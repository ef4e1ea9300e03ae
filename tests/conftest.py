"""Fixtures for the whole test tree."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _root_log_handlers_restored() -> Iterator[None]:
    """Service commands run through typer's ``CliRunner`` install the product's stderr handler on the root
    logger while ``sys.stderr`` is the runner's buffer; left in place it writes to a closed file in every later
    test. Each test gets the root logger's handlers and level back as they were."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
    for h in handlers:
        if h not in root.handlers:
            root.addHandler(h)
    root.setLevel(level)
