"""The lock files agree with pyproject.toml: every requirement of the product (and of its extras) is locked at a
version inside its declared range, and the lock of the run time is closed (every locked distribution's own
requirements are locked too, at versions they accept), so the image's ``pip install -r requirements.lock`` then
``pip install --no-deps .`` is the environment CI tests."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
EXTRAS = PROJECT["optional-dependencies"]


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(path: Path) -> dict[str, Version]:
    """``{canonical name: version}`` of a lock file (``name==version`` lines, ``-r`` includes followed)."""
    pins: dict[str, Version] = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("-r "):
            pins.update(read_lock(path.parent / line[3:].strip()))
            continue
        name, sep, version = line.partition("==")
        assert sep, f"{path.name}: {line!r} is not an exact pin"
        pins[canonical(name.split("[")[0])] = Version(version)
    return pins


RUNTIME = read_lock(ROOT / "requirements.lock")
DEV = read_lock(ROOT / "requirements-dev.lock")


def _applies(req: Requirement, extra: str = "") -> bool:
    return req.marker is None or req.marker.evaluate({**default_environment(), "extra": extra})


@pytest.mark.parametrize(
    "lock_name,groups",
    [("requirements.lock", ("", "service", "s3")), ("requirements-dev.lock", ("", "service", "s3", "test", "dev"))],
)
def test_every_declared_requirement_is_locked_inside_its_range(lock_name, groups):
    lock = RUNTIME if lock_name == "requirements.lock" else DEV
    checked = 0
    for group in groups:
        for text in PROJECT["dependencies"] if group == "" else EXTRAS[group]:
            req = Requirement(text)
            if not _applies(req):
                continue
            name = canonical(req.name)
            assert name in lock, f"{req.name} ({group or 'base'}) is not in {lock_name}"
            assert req.specifier.contains(lock[name], prereleases=True), (
                f"{lock_name} pins {req.name}=={lock[name]}, outside pyproject's {req.specifier}"
            )
            checked += 1
    assert checked >= 20


def test_the_runtime_lock_holds_no_test_or_lint_tool():
    for text in EXTRAS["test"] + EXTRAS["dev"]:
        name = canonical(Requirement(text).name)
        if name not in {canonical(Requirement(r).name) for r in PROJECT["dependencies"] + EXTRAS["service"]}:
            assert name not in RUNTIME, f"{name} is a test/lint tool but requirements.lock installs it in the image"


def test_the_runtime_lock_is_closed_under_the_installed_distributions_requirements():
    """Each distribution of requirements.lock, as installed here (CI installs exactly the lock), has its own
    run-time requirements in the lock at accepted versions: nothing the image needs is missing from it."""
    from importlib import metadata

    missing: list[str] = []
    for name, version in RUNTIME.items():
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            missing.append(f"{name} is locked but not installed in the test environment")
            continue
        assert Version(dist.version) == version, f"{name}: installed {dist.version}, locked {version}"
        for text in dist.requires or []:
            req = Requirement(text)
            if not _applies(req):  # extras of the dependency that the product does not ask for
                continue
            dep = canonical(req.name)
            if dep not in RUNTIME:
                missing.append(f"{name} needs {req} and requirements.lock has no {req.name}")
            elif not req.specifier.contains(RUNTIME[dep], prereleases=True):
                missing.append(f"{name} needs {req}, requirements.lock pins {RUNTIME[dep]}")
    assert not missing, "\n".join(missing)
