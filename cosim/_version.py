"""The version of mk-cosim, its one source: packaging reads it (pyproject.toml, ``tool.setuptools.dynamic``)."""

from __future__ import annotations

__all__ = ["__version__"]

__version__ = "0.1.0"
