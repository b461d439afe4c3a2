"""Packaging: one version, and the license shipped."""

from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import cosim
from cosim import _version

if sys.version_info >= (3, 11):
    import tomllib
else:  # the test extra installs tomli on 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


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
