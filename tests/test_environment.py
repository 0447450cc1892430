"""The tested set of packages: constraints.txt pins every requirement of the project, within
pyproject.toml's ranges, the README's set-up and CI install with it, and the bit-comparing tests'
reference versions are its pins (so updating the lock means updating those references, on purpose)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

tomllib = pytest.importorskip("tomllib")  # Python 3.11+, the Python the lock was resolved for

ROOT = Path(__file__).resolve().parents[1]


def lock() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, ver = line.partition("==")
            assert sep and ver and not re.search(r"[<>=!~;\s]", ver), f"constraints.txt: {line!r} is not name==version"
            pins[canonicalize_name(name)] = ver
    return pins


def requirements(extra: str | None = None, seen: set[str] | None = None) -> list[Requirement]:
    """The project's requirements, and an extra's, with the extras they name (regnet[datagen]) expanded."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    seen = set() if seen is None else seen
    reqs = [Requirement(r) for r in (project["dependencies"] if extra is None else project["optional-dependencies"][extra])]
    out = []
    for r in reqs:
        if canonicalize_name(r.name) == "regnet":
            for e in sorted(r.extras - seen):
                seen.add(e)
                out += requirements(e, seen)
        else:
            out.append(r)
    return out


def test_lock_pins_every_requirement_within_its_range() -> None:
    pins = lock()
    for r in requirements() + requirements("test"):
        name = canonicalize_name(r.name)
        assert name in pins, f"constraints.txt pins no {r.name}"
        assert r.specifier.contains(pins[name], prereleases=True), f"constraints.txt: {r.name}=={pins[name]} is outside {r}"
    assert pins["torch"] == "2.13.0"  # the CPU build on this machine's disk


def test_bit_references_name_the_locked_versions() -> None:
    from test_datagen import REFERENCE_VERSIONS

    pins = lock()
    assert {k: pins[canonicalize_name(k)] for k in REFERENCE_VERSIONS} == REFERENCE_VERSIONS


def test_readme_and_ci_install_with_the_lock() -> None:
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^pip install -c constraints\.txt \.", readme, re.M)
    assert re.search(r'^pip install -c constraints\.txt "\.\[test\]"', readme, re.M)
    assert re.search(r'pip install [^\n]*-c constraints\.txt "\.\[test\]"', ci)
