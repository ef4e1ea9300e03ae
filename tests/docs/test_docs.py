"""The documentation is executable and current.

- Every fenced block ```` ```sh run ```` of ``docs/*.md`` runs, in file order, as one bash script per document
  (``set -euo pipefail``) in a fresh directory, against a fresh embedded service (``atcbias serve``: API and
  worker, SQLite, local storage) whose URL and data directory are in ``ATCBIAS_URL`` and ``ATCBIAS_DATA_DIR``,
  with ``atcbias`` on the PATH; the recordings are simulated by the examples themselves.
- Every ```` ```json ```` block parses; one labelled with a schema name (```` ```json ErrorResponse ````)
  validates against that schema of ``docs/openapi.json``.
- ``docs/openapi.json`` and the generated sections are what ``make docs`` writes from the code now.
- Every relative link of ``docs/*.md`` and ``README.md`` points at a file of the repository.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import jsonschema
import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
FENCE = re.compile(r"^```(?P<info>[^\n`]*)\n(?P<code>.*?)^```\s*$", re.MULTILINE | re.DOTALL)
RUN_TIMEOUT_S = 1800


def blocks(path: Path) -> list[tuple[str, str, int]]:
    """``(info string, code, line number)`` of every fenced block of a Markdown file."""
    text = path.read_text(encoding="utf-8")
    return [
        (m.group("info").strip(), m.group("code"), text.count("\n", 0, m.start()) + 1) for m in FENCE.finditer(text)
    ]


def markdown_files() -> list[Path]:
    return sorted(DOCS.glob("*.md"))


def runnable_docs() -> list[Path]:
    return [p for p in markdown_files() if any(info.split()[1:2] == ["run"] for info, _, _ in blocks(p))]


def load_generator():
    spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "scripts" / "gen_docs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# --------------------------------------------------------------------------------------------------
# Static checks
# --------------------------------------------------------------------------------------------------


def test_generated_docs_are_current():
    stale = load_generator().stale()
    assert not stale, f"out of date: {[str(p.relative_to(ROOT)) for p in stale]}; run: make docs"


def test_generated_sections_are_filled():
    gen = load_generator()
    names = set()
    for path in markdown_files():
        for m in gen.MARKER.finditer(path.read_text(encoding="utf-8")):
            names.add(m.group("name"))
            assert m.group("body").count("\n") >= 3, (path.name, m.group("name"))
    assert names == set(gen.SECTIONS), names ^ set(gen.SECTIONS)


def test_json_examples_parse_and_match_their_schema():
    doc = json.loads((DOCS / "openapi.json").read_text())
    checked = 0
    for path in markdown_files():
        for info, code, line in blocks(path):
            words = info.split()
            if not words or words[0] != "json":
                continue
            try:
                value = json.loads(code)
            except json.JSONDecodeError as exc:
                raise AssertionError(f"{path.name}:{line}: not JSON: {exc}") from None
            if len(words) > 1:
                schema = {"$ref": f"#/components/schemas/{words[1]}", "components": doc["components"]}
                try:
                    jsonschema.validate(value, schema, cls=jsonschema.Draft202012Validator)
                except jsonschema.ValidationError as exc:
                    raise AssertionError(f"{path.name}:{line}: not a valid {words[1]}: {exc.message}") from None
            checked += 1
    assert checked >= 5


def test_relative_links_resolve():
    broken = []
    for path in [*markdown_files(), ROOT / "README.md"]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text(encoding="utf-8")):
            if re.match(r"^[a-z]+:", target):
                continue
            if not (path.parent / target).exists():
                broken.append(f"{path.relative_to(ROOT)} -> {target}")
    assert not broken, broken
    index = (DOCS / "README.md").read_text()
    assert all(p.name in index for p in markdown_files() if p.name != "README.md")


def test_every_endpoint_and_error_code_is_in_api_md():
    gen = load_generator()
    text = gen.MARKER.sub("", (DOCS / "api.md").read_text())  # the prose, not the generated tables
    doc = json.loads((DOCS / "openapi.json").read_text())
    for path, item in doc["paths"].items():
        for method in item:
            shown = re.sub(r"\{[a-z]+_id\}", "{id}", path)
            assert f"`{method.upper()} {shown}`" in text, (method, path)
    from api.errors import HTTP_STATUS

    full = (DOCS / "api.md").read_text()
    for code in HTTP_STATUS:
        assert f"`{code.value}`" in full, code


# --------------------------------------------------------------------------------------------------
# Runnable examples
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def docs_service(tmp_path_factory) -> Iterator[dict[str, str]]:
    """A fresh embedded service (``atcbias serve``) and the environment of the examples."""
    from cli.commands.service import free_port, wait_healthy
    from tests.service.conftest import Proc

    tmp = tmp_path_factory.mktemp("docs-service")
    data = tmp / "data"
    bindir = tmp / "bin"
    bindir.mkdir()
    wrapper = bindir / "atcbias"
    wrapper.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m cli.main "$@"\n')
    wrapper.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ATCBIAS_")}
    env.update(
        {
            "PYTHONPATH": os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
            "PATH": f"{bindir}{os.pathsep}{env.get('PATH', '')}",
            "ATCBIAS_DATA_DIR": str(data),
        }
    )
    port = free_port()
    proc = Proc([sys.executable, "-m", "cli.main", "serve", "--port", str(port)], env, tmp / "serve.log")
    try:
        try:
            wait_healthy(f"http://127.0.0.1:{port}", proc.popen, 120)
        except RuntimeError as exc:
            raise AssertionError(f"{exc}\n{proc.tail()}") from exc
        yield {**env, "ATCBIAS_URL": f"http://127.0.0.1:{port}", "_log": str(proc.log)}
    finally:
        proc.stop()


@pytest.mark.parametrize("doc", runnable_docs(), ids=lambda p: p.name)
def test_runnable_examples(doc, docs_service, tmp_path):
    lines = ["set -euo pipefail"]
    for info, code, line in blocks(doc):
        if info.split()[:2] == ["sh", "run"]:
            lines += [f"echo '### {doc.name}:{line}' >&2", code]
    script = tmp_path / "examples.sh"
    script.write_text("\n".join(lines) + "\n")
    env = {k: v for k, v in docs_service.items() if not k.startswith("_")}
    r = subprocess.run(
        ["bash", str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    if r.returncode != 0:
        log = Path(docs_service["_log"]).read_text(errors="replace").splitlines()[-30:]
        raise AssertionError(
            f"{doc.name}: an example failed (exit {r.returncode})\n--- stderr\n{r.stderr[-4000:]}\n"
            f"--- stdout\n{r.stdout[-2000:]}\n--- service log\n" + "\n".join(log)
        )
    assert r.stderr.count("### ") == sum(info.split()[:2] == ["sh", "run"] for info, _, _ in blocks(doc))
