"""Shared fixtures: the real FMUs, built by pythonfmu (in a subprocess) once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.build import ensure_fmus


@pytest.fixture(scope="session")
def fmus() -> dict[str, Path]:
    """Up-to-date plant and controller FMUs of this checkout (built if missing or stale)."""
    return ensure_fmus()
