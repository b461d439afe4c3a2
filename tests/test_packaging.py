"""Packaging: one version, the license shipped, and the lowest versions CI tests equal to those declared."""

from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

import cosim
from cosim import _version

if sys.version_info >= (3, 11):
    import tomllib
else:  # the test extra installs tomli on 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
MIN_VERSIONS = ROOT / ".ci" / "min-versions.txt"


def test_the_installed_version_is_the_version_module() -> None:
    # a failure here after changing cosim/_version.py: reinstall (pip install -e .) to refresh the metadata
    assert importlib.metadata.version("mk-cosim") == _version.__version__
    assert PYPROJECT["project"]["dynamic"] == ["version"]
    assert "version" not in PYPROJECT["project"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "cosim._version.__version__"}


def test_the_package_names_the_same_version() -> None:
    assert cosim.__version__ == _version.__version__


def test_the_license_is_mit_and_its_text_is_shipped() -> None:
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n\nCopyright (c) 2026 the mk-cosim authors\n")
    metadata = importlib.metadata.metadata("mk-cosim")
    assert metadata["License-Expression"] == "MIT"
    assert metadata.get_all("License-File") == ["LICENSE"]


def _lower_bound(requirement: Requirement) -> Version:
    """The one version a runtime dependency's specifier starts at (``>=X`` or ``==X``)."""
    specifiers = list(requirement.specifier)
    assert len(specifiers) == 1, f"{requirement}: one lower bound (>= or ==) per runtime dependency"
    assert specifiers[0].operator in (">=", "=="), f"{requirement}: the lowest allowed version must be tested"
    return Version(specifiers[0].version)


def test_the_minimum_versions_ci_tests_are_the_declared_lower_bounds() -> None:
    """``.ci/run`` tests ``.ci/min-versions.txt`` in a second venv: each runtime dependency pinned at its bound."""
    requirements = map(Requirement, PYPROJECT["project"]["dependencies"])
    declared = {  # those for this Python only (tomli: before 3.11)
        canonicalize_name(req.name): _lower_bound(req)
        for req in requirements
        if req.marker is None or req.marker.evaluate()
    }
    lines = [line.split("#", 1)[0].strip() for line in MIN_VERSIONS.read_text().splitlines()]
    pinned = {}
    for line in filter(None, lines):
        req = Requirement(line)
        (spec,) = req.specifier
        assert spec.operator == "==", line
        pinned[canonicalize_name(req.name)] = Version(spec.version)
    assert pinned == declared  # as versions: 1.26 == 1.26.0


def test_the_wheel_ships_every_module(tmp_path: Path) -> None:
    """A non-editable install gets every module of ``cosim`` and ``fmu_src``, subpackages included.

    Built as ``pip install .`` builds it (in an isolated environment with the build-system's setuptools).
    """
    import subprocess
    import zipfile

    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert build.returncode == 0, build.stderr
    (wheel,) = tmp_path.glob("mk_cosim-*.whl")
    shipped = set(zipfile.ZipFile(wheel).namelist())
    wanted = {
        p.relative_to(ROOT).as_posix() for package in ("cosim", "fmu_src") for p in (ROOT / package).rglob("*.py")
    }
    assert wanted - shipped == set()
